"""Writing synthetic BOP datasets: parallel, resumable, deterministic for a seed.

Layout of ``OUT`` (BOP, so the same reader serves real T-LESS)::

    OUT/synth_config.json        settings, seed, image count, cornet version
    OUT/models/obj_XXXXXX.ply, models_info.json
    OUT/SPLIT/SCENE/rgb/IMAGE.jpg, depth/IMAGE.png (depth_scale 0.1 mm), mask/, mask_visib/,
                    scene_camera.json, scene_gt_info.json, scene_corners.json, scene_gt.json

A scene folder holds ``images_per_scene`` images and is complete when its scene_gt.json
exists, which is written last; a stopped run leaves incomplete scenes, which a rerun
deletes and makes again (each image is a pure function of seed, scene and image id).

scene_corners.json (format ``cornet-scene-corners/1``) follows COCO's keypoint conventions::

    {"format": ..., "spacing": s, "sigma": [[I], [Σ1], [Σ2]],
     "images": {"IM_ID": [{"gt_index", "obj_id", "corner_id", "bbox": [x, y, w, h],
                           "keypoints": [x1, y1, v1, ... x7, y7, v7], "sigma": 0|1|2,
                           "occluded", "visible_fraction", "positive", "convex_edges"}]}}

with every corner whose apex is in the image and that faces the camera; ``positive`` marks
those the detector must find, ``keypoints`` are in canonical order (v = 2 for a positive);
``convex_edges`` (0–3) counts the corner's convex edges (3: an outer corner, 0: an inner one).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cornet import __version__
from cornet.corners import PERMUTATIONS, Corners, extract_corners
from cornet.data.bop import (
    ImageAnnotation,
    bbox_of_mask,
    pose_to_bop,
    write_models_info,
    write_scene_image,
    write_scene_json,
)
from cornet.errors import CornetError
from cornet.io import InputError, read_json, write_bytes, write_json
from cornet.mesh import CadModel, load_mesh
from cornet.parallel import run_tasks
from cornet.synth.depth_sensor import structured_light_depth
from cornet.synth.labels import CornerLabels, label_corners
from cornet.synth.random_parts import random_parts
from cornet.synth.scene import (
    SceneSettings,
    SceneSpec,
    photo_finish,
    primitive_library,
    render_scene,
    sample_scene,
)

SCENE_CORNERS_FORMAT = "cornet-scene-corners/1"
CONFIG_NAME = "synth_config.json"
DEPTH_SCALE = 0.1


@dataclass(frozen=True)
class SynthJob:
    """Everything that decides a dataset's content."""

    settings: SceneSettings
    images: int
    seed: int = 0
    images_per_scene: int = 25
    split: str = "train_synth"

    @property
    def scene_count(self) -> int:
        return math.ceil(self.images / self.images_per_scene)

    def images_in_scene(self, scene_id: int) -> int:
        return min(self.images_per_scene, self.images - scene_id * self.images_per_scene)

    def to_json(self) -> dict:
        return {
            "cornet_version": __version__,
            "seed": self.seed,
            "images": self.images,
            "images_per_scene": self.images_per_scene,
            "split": self.split,
            "settings": dataclasses.asdict(self.settings),
        }

    @staticmethod
    def from_json(data: dict) -> SynthJob:
        raw = dict(data["settings"])
        settings = SceneSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})
        return SynthJob(settings, int(data["images"]), int(data["seed"]), int(data["images_per_scene"]), data["split"])


@dataclass
class SynthImage:
    """One generated image and its annotations."""

    spec: SceneSpec
    rgb: np.ndarray
    depth: np.ndarray
    masks: np.ndarray  # (N, H, W) full silhouettes of the instances with ground truth
    masks_visib: np.ndarray
    gt_objects: list[int]  # indices into spec.objects that have ground truth
    labels: list[CornerLabels | None]  # per gt instance (None: corners not labelled)


def find_model_file(folder: Path, obj_id: int) -> Path:
    """obj_XXXXXX.ply (BOP) or obj_XX.ply (T-LESS models_cad) in ``folder``."""
    for name in (f"obj_{obj_id:06d}.ply", f"obj_{obj_id:02d}.ply"):
        if (folder / name).exists():
            return folder / name
    raise InputError(
        f"{folder}: no model file for object {obj_id} (looked for obj_{obj_id:06d}.ply, obj_{obj_id:02d}.ply)"
    )


class SceneMaker:
    """Per-process state: models, their corners, the renderer. Makes images on demand."""

    def __init__(self, job: SynthJob, models_dir: Path) -> None:
        from cornet.render import get_renderer

        self.job = job
        ids = sorted(set(job.settings.objects) | set(job.settings.distractors))
        self.models: dict[int, CadModel] = {i: load_mesh(find_model_file(models_dir, i)) for i in ids}
        self.models.update(random_parts(job.settings.random_parts, job.settings.random_part_family))
        self.corners: dict[int, Corners] = {i: extract_corners(m) for i, m in self.models.items()}
        self.primitives = primitive_library() if job.settings.primitives[1] > 0 else []
        self.renderer = get_renderer()

    def make(self, scene_id: int, im_id: int) -> SynthImage:
        settings = self.job.settings
        rng = np.random.default_rng([self.job.seed, scene_id, im_id])
        spec = sample_scene(rng, settings, self.models, self.primitives)
        out = render_scene(spec, self.renderer)
        if settings.shadows or settings.sensor:  # its own draws: the scene's stay as they were
            photo_rng = np.random.default_rng([self.job.seed, scene_id, im_id, 1])
            out = dataclasses.replace(out, rgb=photo_finish(spec, out, settings, photo_rng))
        depth = out.depth  # the labels below see the perfect depth, the file the camera's
        if settings.depth_sensor == "structured-light":
            depth_rng = np.random.default_rng([self.job.seed, scene_id, im_id, 2])
            depth = structured_light_depth(out.depth, out.normals, out.rgb, spec.camera.fx, depth_rng)
        gt_objects = [k for k, o in enumerate(spec.objects) if o.obj_id > 0]
        masks = out.silhouettes[gt_objects]
        masks_visib = np.stack([out.instance == k for k in gt_objects]) if gt_objects else masks
        labels: list[CornerLabels | None] = []
        for k in gt_objects:
            placed = spec.objects[k]
            if not (settings.label_corners and placed.labelled):
                labels.append(None)
                continue
            labels.append(
                label_corners(
                    self.corners[placed.obj_id],
                    settings.spacing,
                    placed.pose,
                    spec.camera,
                    out.depth,
                    out.instance,
                    k,
                    out.silhouettes[k],
                    depth_tolerance=max(3.0, 0.02 * placed.model.diameter),
                )
            )
        return SynthImage(spec, out.rgb, depth, masks, masks_visib, gt_objects, labels)


def _corner_records(
    labels: CornerLabels, corners: Corners, gt_index: int, obj_id: int, width: int, height: int
) -> list[dict]:
    records = []
    for i in range(len(labels.corner_id)):
        apex = labels.points[i, 0]
        if not (labels.facing[i] and 0 <= apex[0] < width and 0 <= apex[1] < height):
            continue
        x0, y0, x1, y1 = labels.box[i]
        flag = 2 if labels.positive[i] else 1
        records.append(
            {
                "gt_index": gt_index,
                "obj_id": obj_id,
                "corner_id": int(labels.corner_id[i]),
                "bbox": [
                    round(float(x0), 2),
                    round(float(y0), 2),
                    round(float(x1 - x0), 2),
                    round(float(y1 - y0), 2),
                ],
                "keypoints": [v for x, y in labels.points[i] for v in (round(float(x), 2), round(float(y), 2), flag)],
                "sigma": int(labels.sigma[i]),
                "occluded": bool(labels.occluded[i]),
                "visible_fraction": round(float(labels.visible_fraction[i]), 3),
                "positive": bool(labels.positive[i]),
                "convex_edges": int(corners.edge_convex[labels.corner_id[i]].sum()),
            }
        )
    return records


def write_scene(maker: SceneMaker, out: Path, scene_id: int, count: int | None = None) -> int:
    """Make and write the images of one scene (``count``, default: the job's share);
    scene_gt.json last. Returns the image count."""
    job = maker.job
    scene_dir = out / job.split / f"{scene_id:06d}"
    if scene_dir.exists():
        shutil.rmtree(scene_dir)  # an incomplete scene from a stopped run
    annotations, corner_images = [], {}
    count = job.images_in_scene(scene_id) if count is None else count
    for im_id in range(count):
        image = maker.make(scene_id, im_id)
        write_scene_image(scene_dir, im_id, image.rgb, image.depth, image.masks, image.masks_visib, DEPTH_SCALE)
        gts, infos, corners = [], [], []
        for gt_index, k in enumerate(image.gt_objects):
            placed = image.spec.objects[k]
            gts.append({**pose_to_bop(placed.pose), "obj_id": placed.obj_id})
            px_all, px_visib = int(image.masks[gt_index].sum()), int(image.masks_visib[gt_index].sum())
            infos.append(
                {
                    "bbox_obj": bbox_of_mask(image.masks[gt_index]),
                    "bbox_visib": bbox_of_mask(image.masks_visib[gt_index]),
                    "px_count_all": px_all,
                    "px_count_valid": px_all,
                    "px_count_visib": px_visib,
                    "visib_fract": round(px_visib / px_all, 6) if px_all else 0.0,
                }
            )
            if image.labels[gt_index] is not None:
                corners += _corner_records(
                    image.labels[gt_index],
                    maker.corners[placed.obj_id],
                    gt_index,
                    placed.obj_id,
                    image.spec.camera.width,
                    image.spec.camera.height,
                )
        annotations.append(ImageAnnotation(im_id, image.spec.camera, DEPTH_SCALE, gts, infos))
        corner_images[str(im_id)] = corners
    write_json(
        scene_dir / "scene_corners.json",
        {
            "format": SCENE_CORNERS_FORMAT,
            "spacing": job.settings.spacing,
            "sigma": [p.tolist() for p in PERMUTATIONS],
            "images": corner_images,
        },
        indent=None,
    )
    write_scene_json(scene_dir, annotations)
    return count


def scene_complete(out: Path, job: SynthJob, scene_id: int) -> bool:
    return (out / job.split / f"{scene_id:06d}" / "scene_gt.json").exists()


def prepare_dataset(out: Path, job: SynthJob, models_dir: Path) -> None:
    """Create ``out`` with its config and models, or check that it was made by this job."""
    config_path = out / CONFIG_NAME
    if config_path.exists():
        existing = read_json(config_path)
        wanted = json.loads(json.dumps(job.to_json()))  # tuples compare as the lists stored
        # A dataset written before a setting existed was made with its default.
        defaults = json.loads(json.dumps(dataclasses.asdict(SceneSettings())))
        if isinstance(existing.get("settings"), dict):
            existing["settings"] = {**defaults, **existing["settings"]}
        mismatched = [k for k in ("seed", "images_per_scene", "split", "settings") if existing.get(k) != wanted[k]]
        if mismatched:
            raise InputError(
                f"{out} was made with other settings ({', '.join(mismatched)} differ): resume it with the "
                f"same options, or choose another --out"
            )
    copy_models(out, sorted(set(job.settings.objects) | set(job.settings.distractors)), models_dir,
                job.settings.random_parts, job.settings.random_part_family)  # fmt: skip
    write_json(config_path, job.to_json())


def copy_models(
    out: Path, obj_ids: list[int], models_dir: Path, random_part_count: int = 0, random_part_family: str = "machined"
) -> None:
    """models/obj_XXXXXX.ply for each id and the first ``random_part_count`` random parts of
    ``random_part_family``, and a models_info.json covering all models there."""
    folder = out / "models"
    for obj_id in obj_ids:
        target = folder / f"obj_{obj_id:06d}.ply"
        if not target.exists():
            write_bytes(target, find_model_file(models_dir, obj_id).read_bytes())
    for obj_id, model in random_parts(random_part_count, random_part_family).items():
        target = folder / f"obj_{obj_id:06d}.ply"
        if not target.exists():
            write_bytes(target, model.trimesh.export(file_type="ply"))
    infos = {int(p.stem[4:]): load_mesh(p).info() for p in sorted(folder.glob("obj_*.ply"))}
    write_models_info(folder / "models_info.json", infos)


_WORKER: SceneMaker | None = None


def _init_worker(job: SynthJob, models_dir: Path) -> None:
    global _WORKER
    import warnings

    warnings.simplefilter("ignore")  # mesh warnings were shown once by the parent
    _WORKER = SceneMaker(job, models_dir)


def _work(task: tuple[Path, int]) -> tuple[int, int]:
    out, scene_id = task
    assert _WORKER is not None
    return scene_id, write_scene(_WORKER, out, scene_id)


def synthesize(
    out: str | Path,
    job: SynthJob,
    models_dir: str | Path,
    workers: int | None = 2,
    progress: bool = True,
    ray: str | None = None,
) -> int:
    """Write (or complete) the dataset of ``job`` under ``out``; returns images written now.
    Scenes are made by ``workers`` processes, or on the Ray cluster ``ray``
    (``cornet.parallel.run_tasks``); the files are the same either way."""
    out, models_dir = Path(out), Path(models_dir)
    if not models_dir.is_dir():
        raise InputError(f"{models_dir}: no such models folder")
    prepare_dataset(out, job, models_dir)
    pending = [s for s in range(job.scene_count) if not scene_complete(out, job, s)]
    total = sum(job.images_in_scene(s) for s in pending)
    done_before = job.images - total
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=job.images, initial=done_before, unit="img", desc=f"synth {out.name}", smoothing=0.05)
    written = 0
    try:
        tasks = [(out.resolve(), s) for s in pending]
        for _, count in run_tasks(_work, tasks, _init_worker, (job, models_dir.resolve()), workers, ray):
            written += count
            if bar:
                bar.update(count)
    except OSError as error:
        if error.errno == 28:  # ENOSPC
            raise CornetError(
                f"{out}: the disk is full. Free space and run the same command again: complete scenes "
                f"are kept, the unfinished ones are made again"
            ) from None
        raise
    finally:
        if bar:
            bar.close()
    return written
