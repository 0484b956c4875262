"""Scoring pose estimates against a BOP dataset's ground truth, instance by instance.

For every annotated instance of a target object (visib_fract ≥ ``min_visib``), the
estimates of that object in that image, best score first, are matched to the image's
instances of the object greedily by symmetry-aware ADD; each estimate serves one instance.
An instance without an estimate counts as missed (infinite errors, IoU 0).

Symmetries come from models_info.json when the file lists any (a curated BOP file);
otherwise they are found from the geometry (``cornet.symmetry``), continuous ones
discretised every 10° as the BOP toolkit does.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from cornet.data.bop import BopDataset
from cornet.eval.bop_results import Estimate
from cornet.eval.metrics import (
    add,
    add_symmetric,
    adi,
    mask_iou,
    mspd,
    mssd,
    rotation_error_deg,
    translation_error,
    vsd,
)
from cornet.geometry import axis_angle_to_matrix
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
        """The paper's AD{D|I}: ADI for symmetric objects, ADD otherwise."""
        return self.adi if self.symmetric else self.add


def discrete_symmetries(info, continuous_steps: int = 36) -> list[np.ndarray]:
    """Discrete transforms, with continuous symmetries sampled every 360° / steps."""
    transforms = [np.asarray(T, float).reshape(4, 4) for T in info.symmetries_discrete]
    for axis, offset in info.symmetries_continuous:
        for k in range(1, continuous_steps):
            R = axis_angle_to_matrix(np.asarray(axis, float), 2 * math.pi * k / continuous_steps)
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = np.asarray(offset, float) - R @ np.asarray(offset, float)
            transforms.append(T)
    return transforms


class SymmetrySource:
    """Symmetries per object: from models_info.json if it lists any, else from geometry."""

    def __init__(self, dataset: BopDataset) -> None:
        self.dataset = dataset
        infos = dataset.models_info
        self.from_file = any(i.symmetries_discrete or i.symmetries_continuous for i in infos.values())
        self._cache: dict[int, list[np.ndarray]] = {}

    def __call__(self, obj_id: int) -> list[np.ndarray]:
        if obj_id not in self._cache:
            if self.from_file:
                info = self.dataset.models_info[obj_id]
            else:
                from cornet.symmetry import find_symmetries

                found = find_symmetries(self.dataset.model(obj_id))
                info = self.dataset.model(obj_id).info()
                info = type(info)(info.diameter, info.min_xyz, info.size_xyz, found.discrete, found.continuous)
            self._cache[obj_id] = discrete_symmetries(info)
        return self._cache[obj_id]


def score_estimates(
    dataset: BopDataset,
    estimates: list[Estimate],
    targets: list[tuple[int, int]],
    images: dict[int, list[int]] | None = None,
    min_visib: float = 0.1,
    points_per_model: int = 2000,
) -> list[InstanceResult]:
    """Per-instance errors for the (scene, obj) ``targets``, on ``images[scene]`` (default:
    every image of the scene showing the object)."""
    by_image: dict[tuple[int, int, int], list[Estimate]] = defaultdict(list)
    for e in estimates:
        by_image[(e.scene_id, e.im_id, e.obj_id)].append(e)
    symmetries = SymmetrySource(dataset)
    renderer = get_renderer()
    points: dict[int, np.ndarray] = {}
    results = []
    for scene_id, obj_id in targets:
        model = dataset.model(obj_id)
        if obj_id not in points:
            points[obj_id] = model.sample_points(points_per_model, seed=0)
        pts, sym = points[obj_id], symmetries(obj_id)
        diameter = dataset.models_info[obj_id].diameter if obj_id in dataset.models_info else model.diameter
        wanted = None if images is None else set(images.get(scene_id, []))
        for record in dataset.images(scene_id):
            if wanted is not None and record.im_id not in wanted:
                continue
            instances = [k for k, g in enumerate(record.gts) if g.obj_id == obj_id]
            if not instances:
                continue
            candidates = sorted(by_image.get((scene_id, record.im_id, obj_id), []), key=lambda e: -e.score)
            candidates = candidates[: len(instances)]
            depth_test = record.depth()
            # Greedy matching by symmetry-aware ADD.
            pairs = sorted(
                (
                    add_symmetric(e.pose.R, e.pose.t, record.gts[k].pose.R, record.gts[k].pose.t, pts, sym),
                    c,
                    k,
                )
                for c, e in enumerate(candidates)
                for k in instances
            )
            assigned: dict[int, int] = {}
            used: set[int] = set()
            for _, c, k in pairs:
                if c not in used and k not in assigned:
                    assigned[k] = c
                    used.add(c)
            for k in instances:
                gt = record.gts[k]
                visib = gt.visib_fract if gt.visib_fract is not None else 1.0
                if visib < min_visib:
                    continue
                estimate = candidates[assigned[k]] if k in assigned else None
                results.append(
                    _instance_result(
                        record, k, obj_id, estimate, pts, sym, model, diameter, depth_test, renderer, visib
                    )
                )
    return results


def _instance_result(
    record, k, obj_id, estimate, pts, sym, model, diameter, depth_test, renderer, visib
) -> InstanceResult:
    gt = record.gts[k]
    symmetric = len(sym) > 0
    base = dict(
        scene_id=record.scene_id, im_id=record.im_id, obj_id=obj_id, gt_index=k, visib_fract=visib,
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
