"""Scoring pose estimates against a BOP dataset's ground truth, per instance and per image.

Per instance (BOP's count): in each image, the estimates of a target object, best score
first and at most as many as the image has instances of it, each take the nearest instance
not yet taken, by AD{D|I}, as the BOP toolkit matches them (it matches anew at every
threshold, keeping only matches under the threshold; cornet matches once, so that every
figure of a report describes the same pairs). Every instance with visib_fract ≥
``min_visib`` is counted; one without an estimate counts as missed (infinite errors, IoU 0).

Per image (the paper's count): each image showing a valid instance of the object counts
once, judged by its best-scored estimate against the nearest instance.

AD{D|I} uses ADI for the objects the convention names (``cornet.eval.conventions``; BOP's
list by default). ADD, ADI, MSSD and MSPD are computed on the vertices of the models_eval
meshes when the dataset has them (as BOP does), else of the models; ``points="sampled"``
samples the surface evenly instead. MSSD and MSPD use the models' symmetries: from
models_info.json when it lists any (a curated BOP file), otherwise found from the geometry
(``cornet.symmetry``), continuous ones expanded as the BOP toolkit does.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from cornet.data.bop import BopDataset
from cornet.eval.bop_results import Estimate
from cornet.eval.conventions import AdConvention, ad_convention, bop_name
from cornet.eval.metrics import (
    add,
    add_symmetric,
    adi,
    mask_iou,
    mspd,
    mssd,
    rotation_error_deg,
    symmetry_transforms,
    translation_error,
    vsd,
)
from cornet.mesh import ModelInfo
from cornet.render import get_renderer

VSD_DELTA_MM = 15.0
VSD_TAUS = np.arange(0.05, 0.51, 0.05)  # × diameter
THRESHOLDS = np.arange(0.05, 0.51, 0.05)  # MSSD (× diameter), VSD θ
MSPD_THRESHOLDS = np.arange(5, 51, 5)  # px, × image width / 640


@dataclass(frozen=True)
class InstanceResult:
    """Errors of the estimate matched to one ground-truth instance (inf when missed)."""

    scene_id: int
    im_id: int
    obj_id: int
    gt_index: int
    visib_fract: float
    found: bool
    score: float
    symmetric: bool
    add: float
    adi: float
    add_sym: float
    mssd: float
    mspd: float
    vsd: tuple[float, ...] | None  # one per VSD_TAUS, None without depth
    iou: float
    rotation_error: float
    translation_error: float
    diameter: float
    image_width: int

    @property
    def ad_di(self) -> float:
        """The paper's AD{D|I}: ADI for the objects the convention calls symmetric, else ADD."""
        return self.adi if self.symmetric else self.add


@dataclass(frozen=True)
class ImageResult:
    """The paper's per-image count: an image's best-scored estimate of an object against the
    nearest valid instance of the object (inf and IoU 0 when the image has no estimate)."""

    scene_id: int
    im_id: int
    obj_id: int
    instances: int  # valid instances of the object in the image
    found: bool
    ad_di: float
    iou: float
    diameter: float


@dataclass(frozen=True)
class Scores:
    """What :func:`score_estimates` measured, and the choices behind the numbers."""

    instances: list[InstanceResult]
    images: list[ImageResult]
    convention: AdConvention
    points: str  # how the ADD/ADI/MSSD/MSPD point sets were taken, for the report
    skipped: list[str]  # targets that could not be scored, each with its reason
    min_visib: float
    naming: str = ""  # where the dataset's BOP name, which picks the convention, came from

    def convention_line(self) -> str:
        """The report's first line: the AD{D|I} convention and why it is this one."""
        why = f"; {self.naming}" if self.naming else ""
        return f"AD{{D|I}}: {self.convention.description}{why}."


class SymmetrySource:
    """Symmetries per object: from models_info.json if it lists any, else from geometry."""

    def __init__(self, dataset: BopDataset) -> None:
        self.dataset = dataset
        infos = dataset.models_info
        self.from_file = any(i.is_symmetric for i in infos.values())
        self._infos: dict[int, ModelInfo] = {}
        self._transforms: dict[int, list[np.ndarray]] = {}

    def info(self, obj_id: int) -> ModelInfo:
        if obj_id not in self._infos:
            if self.from_file:
                self._infos[obj_id] = self.dataset.models_info[obj_id]
            else:
                from cornet.symmetry import find_symmetries

                model = self.dataset.model(obj_id)
                found = find_symmetries(model)
                info = model.info()
                self._infos[obj_id] = ModelInfo(info.diameter, info.min_xyz, info.size_xyz, found.discrete,
                                                found.continuous)  # fmt: skip
        return self._infos[obj_id]

    def has_symmetries(self, obj_id: int) -> bool:
        return self.info(obj_id).is_symmetric

    def __call__(self, obj_id: int) -> list[np.ndarray]:
        """Every symmetry transform of the object, BOP's expansion (the identity first)."""
        if obj_id not in self._transforms:
            info = self.info(obj_id)
            self._transforms[obj_id] = symmetry_transforms(info.symmetries_discrete, info.symmetries_continuous)
        return self._transforms[obj_id]


POINT_CHOICES = ("vertices", "sampled")


def evaluation_points(dataset: BopDataset, obj_id: int, points: str, count: int) -> np.ndarray:
    """The points ADD, ADI, MSSD and MSPD are computed on: the evaluation model's vertices
    as stored (``vertices``, BOP's choice) or ``count`` points spread over the surface."""
    if points == "vertices":
        return dataset.eval_vertices(obj_id)
    if points == "sampled":
        return dataset.model(obj_id).sample_points(count, seed=0)
    raise ValueError(f"points must be one of {POINT_CHOICES}. Got {points!r}")


def score_estimates(
    dataset: BopDataset,
    estimates: list[Estimate],
    targets: list[tuple[int, int]],
    images: dict[int, list[int]] | None = None,
    min_visib: float = 0.1,
    symmetric: str | None = None,
    dataset_name: str | None = None,
    points: str = "vertices",
    points_per_model: int = 2000,
) -> Scores:
    """Per-instance and per-image errors for the (scene, obj) ``targets``, on ``images[scene]``
    (default: every image of the scene showing the object).

    Args:
        symmetric: the AD{D|I} convention (``cornet.eval.conventions.ad_convention``).
        dataset_name: the BOP dataset name (default: the dataset folder's name, when BOP knows it).
        points: ``vertices`` or ``sampled`` (``points_per_model`` points), see the module doc.
    """
    by_image: dict[tuple[int, int, int], list[Estimate]] = defaultdict(list)
    for e in estimates:
        by_image[(e.scene_id, e.im_id, e.obj_id)].append(e)
    symmetries = SymmetrySource(dataset)
    name = dataset_name.lower() if dataset_name else bop_name(dataset.root.name)
    convention = ad_convention(symmetric, name, symmetries.has_symmetries)
    naming = dataset_naming(dataset.root.name, dataset_name, name, symmetric)
    renderer = get_renderer()
    point_sets: dict[int, np.ndarray] = {}
    instance_results: list[InstanceResult] = []
    image_results: list[ImageResult] = []
    skipped: list[str] = []
    for scene_id, obj_id in targets:
        if scene_id not in dataset.scene_ids:
            skipped.append(f"{scene_id:02d}: {obj_id} (no scene {scene_id} in {dataset.split_dir})")
            continue
        if obj_id not in dataset.object_ids:
            skipped.append(f"{scene_id:02d}: {obj_id} (no model of object {obj_id} in {dataset.models_dir})")
            continue
        model = dataset.model(obj_id)
        if obj_id not in point_sets:
            point_sets[obj_id] = evaluation_points(dataset, obj_id, points, points_per_model)
        pts, sym = point_sets[obj_id], symmetries(obj_id)
        metric = adi if convention.is_symmetric(obj_id) else add
        diameter = dataset.eval_diameter(obj_id)
        wanted = None if images is None else set(images.get(scene_id, []))
        scored_before = len(image_results)
        for record in dataset.images(scene_id):
            if wanted is not None and record.im_id not in wanted:
                continue
            instances = [k for k, g in enumerate(record.gts) if g.obj_id == obj_id]
            valid = [k for k in instances if _visib(record.gts[k]) >= min_visib]
            if not valid:
                continue
            candidates = sorted(by_image.get((scene_id, record.im_id, obj_id), []), key=lambda e: -e.score)
            candidates = candidates[: len(instances)]
            errors = {
                (c, k): metric(e.pose.R, e.pose.t, record.gts[k].pose.R, record.gts[k].pose.t, pts)
                for c, e in enumerate(candidates)
                for k in instances
            }
            assigned: dict[int, int] = {}  # instance → candidate
            for c in range(len(candidates)):  # best score first, as BOP matches
                free = [k for k in instances if k not in assigned]
                if free:
                    assigned[min(free, key=lambda k: errors[(c, k)])] = c
            depth_test = record.depth()
            by_instance = {}
            for k in valid:
                estimate = candidates[assigned[k]] if k in assigned else None
                by_instance[k] = _instance_result(
                    record, k, obj_id, estimate, pts, sym, model, diameter, depth_test, renderer,
                    convention.is_symmetric(obj_id),
                )  # fmt: skip
                instance_results.append(by_instance[k])
            image_results.append(_image_result(record, obj_id, valid, candidates, errors, assigned, by_instance,
                                               model, diameter, renderer))  # fmt: skip
        if len(image_results) == scored_before:
            skipped.append(f"{scene_id:02d}: {obj_id} (object {obj_id} has no instance with visib_fract "
                           f"≥ {min_visib:g} in the scored images of scene {scene_id})")  # fmt: skip
    described = (
        f"the vertices of {dataset.eval_models_dir.name}/ as stored" if points == "vertices"
        else f"{points_per_model} points sampled evenly over each model's surface"
    )  # fmt: skip
    return Scores(instance_results, image_results, convention, described, skipped, min_visib, naming)


def dataset_naming(folder: str, given: str | None, name: str | None, symmetric: str | None) -> str:
    """Why the convention is the one it is: --symmetric, --dataset-name, or the folder's name
    (a T-LESS copy in a folder not called ``tless`` is scored as an unknown dataset)."""
    if symmetric is not None:
        return f"chosen with --symmetric {symmetric}"
    if given:
        return f"the dataset named {given!r} with --dataset-name"
    if name:
        return f"the dataset taken for BOP's {name!r} from its folder's name (--dataset-name to name it otherwise)"
    return (f"the folder name {folder!r} is not a dataset the BOP toolkit lists, so objects with symmetries are "
            "scored with ADI; if it is a copy of one (e.g. T-LESS, where BOP scores every object with ADI), "
            "name it with --dataset-name (e.g. tless)")  # fmt: skip


def bop19_images(dataset: BopDataset) -> dict[int, list[int]] | None:
    """scene → im_ids listed in the dataset's test_targets_bop19.json (None without the file):
    the images a BOP submission's CSV holds estimates for."""
    listed = dataset.targets()
    if listed is None:
        return None
    images: dict[int, set[int]] = defaultdict(set)
    for scene_id, im_id, _, _ in listed:
        images[scene_id].add(im_id)
    return {scene: sorted(ids) for scene, ids in images.items()}


def _visib(gt) -> float:
    return gt.visib_fract if gt.visib_fract is not None else 1.0


def _image_result(
    record, obj_id, valid, candidates, errors, assigned, by_instance, model, diameter, renderer
) -> ImageResult:
    base = dict(scene_id=record.scene_id, im_id=record.im_id, obj_id=obj_id, instances=len(valid), diameter=diameter)
    if not candidates:
        return ImageResult(**base, found=False, ad_di=math.inf, iou=0.0)
    nearest = min(valid, key=lambda k: errors[(0, k)])
    if assigned.get(nearest) == 0:  # the per-instance result of the same pair
        return ImageResult(**base, found=True, ad_di=by_instance[nearest].ad_di, iou=by_instance[nearest].iou)
    depth, _ = renderer.render_depth_normals(
        [model, model], [candidates[0].pose, record.gts[nearest].pose], [record.camera] * 2
    )
    return ImageResult(**base, found=True, ad_di=errors[(0, nearest)], iou=mask_iou(depth[0] > 0, depth[1] > 0))


def _instance_result(
    record, k, obj_id, estimate, pts, sym, model, diameter, depth_test, renderer, symmetric
) -> InstanceResult:
    gt = record.gts[k]
    base = dict(
        scene_id=record.scene_id, im_id=record.im_id, obj_id=obj_id, gt_index=k, visib_fract=_visib(gt),
        symmetric=symmetric, diameter=diameter, image_width=record.camera.width,
    )  # fmt: skip
    if estimate is None:
        inf = math.inf
        return InstanceResult(
            **base, found=False, score=0.0, add=inf, adi=inf, add_sym=inf, mssd=inf, mspd=inf,
            vsd=tuple([1.0] * len(VSD_TAUS)) if depth_test is not None else None, iou=0.0,
            rotation_error=inf, translation_error=inf,
        )  # fmt: skip
    R_e, t_e, R_g, t_g = estimate.pose.R, estimate.pose.t, gt.pose.R, gt.pose.t
    depth, _ = renderer.render_depth_normals([model, model], [estimate.pose, gt.pose], [record.camera] * 2)
    vsd_values = None
    if depth_test is not None:
        visib_gt = record.mask_visib(k)
        if visib_gt is None:
            visib_gt = (depth[1] > 0) & (depth[1] <= depth_test + VSD_DELTA_MM)
        vsd_values = tuple(
            float(v) for v in vsd(depth[0], depth[1], depth_test, visib_gt, VSD_DELTA_MM, VSD_TAUS, diameter)
        )
    return InstanceResult(
        **base,
        found=True,
        score=estimate.score,
        add=add(R_e, t_e, R_g, t_g, pts),
        adi=adi(R_e, t_e, R_g, t_g, pts),
        add_sym=add_symmetric(R_e, t_e, R_g, t_g, pts, sym),
        mssd=mssd(R_e, t_e, R_g, t_g, pts, sym),
        mspd=mspd(R_e, t_e, R_g, t_g, record.camera.K, pts, sym),
        vsd=vsd_values,
        iou=mask_iou(depth[0] > 0, depth[1] > 0),
        rotation_error=rotation_error_deg(R_e, R_g),
        translation_error=translation_error(t_e, t_g),
    )


def average_recalls(results: list[InstanceResult]) -> dict[str, float]:
    """BOP 2019 average recalls: AR_MSSD, AR_MSPD, AR_VSD (when depth exists), and AR."""
    if not results:
        return {"ar_mssd": math.nan, "ar_mspd": math.nan, "ar_vsd": math.nan, "ar": math.nan}
    mssd_rel = np.array([r.mssd / r.diameter for r in results])
    mspd_px = np.array([r.mspd * 640.0 / r.image_width for r in results])
    out = {
        "ar_mssd": float(np.mean([(mssd_rel < th).mean() for th in THRESHOLDS])),
        "ar_mspd": float(np.mean([(mspd_px < th).mean() for th in MSPD_THRESHOLDS])),
    }
    with_depth = [r.vsd for r in results if r.vsd is not None]
    if with_depth:
        errors = np.array(with_depth)  # (N, taus)
        out["ar_vsd"] = float(
            np.mean([(errors[:, t] < th).mean() for t in range(errors.shape[1]) for th in THRESHOLDS])
        )
    else:
        out["ar_vsd"] = math.nan
    available = [v for v in out.values() if not math.isnan(v)]
    out["ar"] = float(np.mean(available))
    return out
