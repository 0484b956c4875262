"""Running cornet over a BOP dataset's targets: parallel, resumable, with a BOP results CSV.

Each image is one task: detect corners once, estimate the poses of the image's target
objects. Finished images are appended to ``OUT/estimates.jsonl`` (one JSON line each, flushed),
so a stopped run skips them when started again; a half-written last line is ignored.
"""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cornet.data.bop import BopDataset
from cornet.eval.bop_results import Estimate
from cornet.geometry import Pose, nearest_rotation
from cornet.io import InputError
from cornet.parallel import run_tasks

if TYPE_CHECKING:
    from cornet.detector.infer import Detections

PAPER_TARGETS = (
    (2, 7),
    (3, 8),
    (4, 26),
    (4, 8),
    (6, 7),
    (8, 20),
    (10, 20),
    (11, 8),
    (12, 7),
    (13, 20),
    (15, 29),
    (14, 20),
)


def parse_targets(text: str) -> list[tuple[int, int]]:
    """ "2:7,3:8" → [(2, 7), (3, 8)]."""
    targets = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            scene, obj = item.split(":")
            targets.append((int(scene), int(obj)))
        except ValueError:
            raise InputError(f"targets must look like SCENE:OBJ,SCENE:OBJ (e.g. 2:7,3:8). Got {item!r}") from None
    return targets


@dataclass(frozen=True)
class DetectionJitter:
    """Gaussian noise of ``sigma_px`` added to every detected control point before the search,
    drawn from ``seed`` and the image's ids (the same noise for an image however the run is
    split or resumed): how far the figures move under a change of the input too small to
    matter tells which differences between two runs are evidence."""

    sigma_px: float
    seed: int

    def apply(self, detections: Detections, scene_id: int, im_id: int) -> Detections:
        from cornet.detector.infer import Detections  # torch: only where detections are made

        rng = np.random.default_rng([self.seed, scene_id, im_id])
        moved = detections.points + rng.normal(0.0, self.sigma_px, detections.points.shape)
        return Detections(detections.boxes, detections.scores, moved)

    def to_json(self) -> dict:
        return {"sigma_px": self.sigma_px, "seed": self.seed}


@dataclass(frozen=True)
class ImageTask:
    scene_id: int
    im_id: int
    obj_ids: tuple[int, ...]


def image_tasks(dataset: BopDataset, targets: list[tuple[int, int]], max_images: int | None) -> list[ImageTask]:
    """Images to process: per target, those showing the object (evenly subsampled to
    ``max_images``); targets of one scene share their images."""
    wanted: dict[tuple[int, int], set[int]] = defaultdict(set)
    for scene_id, obj_id in targets:
        if scene_id not in dataset.scene_ids:
            raise InputError(f"{dataset.split_dir}: no scene {scene_id} (scenes: {dataset.scene_ids[:20]}...)")
        showing = [r.im_id for r in dataset.images(scene_id) if any(g.obj_id == obj_id for g in r.gts)]
        if not showing:
            raise InputError(f"{dataset.scene_dir(scene_id)}: object {obj_id} appears in no image")
        if max_images and len(showing) > max_images:
            showing = [showing[int(i)] for i in np.linspace(0, len(showing) - 1, max_images).round()]
        for im_id in showing:
            wanted[(scene_id, im_id)].add(obj_id)
    return [ImageTask(s, i, tuple(sorted(objs))) for (s, i), objs in sorted(wanted.items())]


def evaluated_images(tasks: list[ImageTask]) -> dict[int, list[int]]:
    images: dict[int, list[int]] = defaultdict(list)
    for task in tasks:
        images[task.scene_id].append(task.im_id)
    return dict(images)


def read_progress(
    path: Path, jitter: DetectionJitter | None = None, mirrored_search: bool = False,
    scales: tuple[float, ...] = (1.0,), depth: bool = False, stop_when_clear: bool = False,
) -> dict[tuple[int, int], dict]:
    """The finished images of ``path`` (an estimates.jsonl); refuses a file written with another
    ``jitter``, another ``mirrored_search`` or ``stop_when_clear`` (``PoseSettings``), other detection ``scales`` or
    with depth where this run has none (or the reverse), whose images a resumed run would mix
    with its own."""
    done = {}
    wanted = jitter.to_json() if jitter else None
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue  # the line a stopped run was writing
            if entry.get("jitter") != wanted:
                raise InputError(
                    f"{path}: written with detection jitter {entry.get('jitter')}, this run has {wanted}; "
                    f"use another --out"
                )
            # Files before these options had none: searched with the mirrored search off, every search run.
            _refuse_other(path, "mirrored_search", entry.get("mirrored_search", False), mirrored_search)
            _refuse_other(path, "stop_when_clear", entry.get("stop_when_clear", False), stop_when_clear)
            written_scales = [float(v) for v in entry.get("scales", [1.0])]  # files before the option had none
            if written_scales != [float(v) for v in scales]:
                listed = ",".join(f"{v:g}" for v in written_scales)
                raise InputError(
                    f"{path}: written with detection scales {listed}, this run has "
                    f"{','.join(f'{v:g}' for v in scales)}; use another --out, or --scales {listed} to continue it"
                )
            written_depth = entry.get("depth", False)  # files before the option had none
            if written_depth != depth:
                raise InputError(
                    f"{path}: written {'with' if written_depth else 'without'} depth, this run "
                    f"{'uses' if depth else 'has none'}; use another --out, or "
                    f"{'--depth' if written_depth else 'no --depth'} to continue it"
                )
            done[(entry["scene_id"], entry["im_id"])] = entry
    return done


def _refuse_other(path: Path, setting: str, written: bool, wanted: bool) -> None:
    """A clear error where ``path`` was written with the search setting ``setting`` otherwise."""
    if written != wanted:
        option = "--" + ("" if written else "no-") + setting.replace("_", "-")
        raise InputError(
            f"{path}: written with {setting} {written}, this run has {wanted}; use another --out, or {option} "
            f"to continue it"
        )


def estimates_of(entries: list[dict]) -> list[Estimate]:
    out = []
    for entry in entries:
        for e in entry["estimates"]:
            pose = Pose(nearest_rotation(np.array(e["R"]).reshape(3, 3)), np.array(e["t"]))
            out.append(Estimate(entry["scene_id"], entry["im_id"], e["obj_id"], e["score"], pose, entry["time"]))
    return out


_STATE: dict = {}


def _init_worker(
    root: str, split: str, checkpoint: str | None, obj_ids: tuple[int, ...], device: str, runtime: str,
    refiner: str | None = None, jitter: DetectionJitter | None = None, mirrored_search: bool = False,
    scales: tuple[float, ...] = (1.0,), depth: bool = False, stop_when_clear: bool = False,
) -> None:
    import warnings

    import torch

    from cornet.detector.infer import Detector
    from cornet.pipeline import Target
    from cornet.pose import PoseSettings

    warnings.simplefilter("ignore")
    torch.set_num_threads(1)  # one core per worker
    dataset = BopDataset(root, split)
    _STATE["dataset"] = dataset
    _STATE["detector"] = Detector(checkpoint, device, runtime=runtime, refiner=refiner, scales=scales)
    _STATE["targets"] = {i: Target.from_model(i, dataset.model(i)) for i in obj_ids}
    _STATE["jitter"] = jitter
    _STATE["settings"] = replace(PoseSettings.for_detector(_STATE["detector"]), mirrored_search=mirrored_search,
                                 stop_when_clear=stop_when_clear)  # fmt: skip
    _STATE["depth"] = depth


def _run_task(task: ImageTask) -> dict:
    from cornet.pipeline import run_image

    record = _STATE["dataset"].image(task.scene_id, task.im_id)
    image = record.rgb()
    targets = [_STATE["targets"][i] for i in task.obj_ids]
    detector, jitter, settings = _STATE["detector"], _STATE["jitter"], _STATE["settings"]
    depth = _depth_of(record) if _STATE["depth"] else None
    if jitter is None:
        result = run_image(image, record.camera, targets, detector, settings=settings, depth=depth)
    else:
        start = time.perf_counter()
        detections = jitter.apply(detector.detect(image), task.scene_id, task.im_id)
        detection_seconds = time.perf_counter() - start
        result = run_image(image, record.camera, targets, detector, detections, settings, depth=depth)
        result.detection_seconds = detection_seconds  # run_image times only the detection it runs
    estimates = [
        {
            "obj_id": obj_id,
            "score": round(h.confidence, 6),
            "inliers": h.inliers,
            "R": h.pose.R.ravel().round(8).tolist(),
            "t": h.pose.t.round(4).tolist(),
        }
        for obj_id, hypotheses in result.poses.items()
        for h in hypotheses
    ]
    return {
        "scene_id": task.scene_id,
        "im_id": task.im_id,
        "time": round(result.seconds, 4),
        "detection_seconds": round(result.detection_seconds, 4),
        "pose_seconds": {str(k): round(v, 4) for k, v in result.pose_seconds.items()},
        "searches": {str(k): stages.searches for k, stages in result.stages.items()},
        "detections": len(result.detections),
        "estimates": estimates,
        "jitter": jitter.to_json() if jitter else None,
        "mirrored_search": settings.mirrored_search,
        "stop_when_clear": settings.stop_when_clear,
        "scales": list(detector.scales),
        "depth": depth is not None,
    }


def _depth_of(record) -> np.ndarray:
    """The image's depth in mm, checked against its camera; a clear error where it has none."""
    from cornet.depth import check_depth

    depth = record.depth()
    if depth is None:
        raise InputError(f"{record.scene_dir}: image {record.im_id} has no depth/{record.im_id:06d}.png (--depth)")
    check_depth(depth, record.camera, str(record.depth_path), record.depth_scale)
    return depth


def run_evaluation(
    dataset: BopDataset,
    tasks: list[ImageTask],
    out: Path,
    checkpoint: str | None = None,
    workers: int | None = 2,
    device: str = "cpu",
    progress: bool = True,
    runtime: str = "torch",
    ray: str | None = None,
    refiner: str | None = None,
    jitter: DetectionJitter | None = None,
    mirrored_search: bool | None = None,
    scales: tuple[float, ...] = (1.0,),
    depth: bool = False,
    stop_when_clear: bool | None = None,
) -> list[dict]:
    """Process every task not yet in OUT/estimates.jsonl, in ``workers`` processes or on the
    Ray cluster ``ray`` (``cornet.parallel.run_tasks``), the detections moved by ``jitter`` if
    given, the pose search with ``PoseSettings.mirrored_search`` and ``stop_when_clear`` as told
    (None: its defaults),
    the detector on the image pyramid ``scales``, with each image's depth where ``depth``
    (``cornet.pose.depth_refine``); returns all entries of the tasks."""
    from cornet.pose import PoseSettings

    mirrored_search = PoseSettings().mirrored_search if mirrored_search is None else mirrored_search
    stop_when_clear = PoseSettings().stop_when_clear if stop_when_clear is None else stop_when_clear
    out.mkdir(parents=True, exist_ok=True)
    log = out / "estimates.jsonl"
    if depth:
        missing = [t for t in tasks if dataset.image(t.scene_id, t.im_id).depth_path is None]
        if missing:
            first = dataset.scene_dir(missing[0].scene_id)
            count = f"{len(missing)} of the {len(tasks)} images have"
            raise InputError(f"--depth: {count} no depth image (e.g. in {first}/depth); leave --depth out")
    done = read_progress(log, jitter, mirrored_search, scales, depth, stop_when_clear)
    pending = [t for t in tasks if (t.scene_id, t.im_id) not in done]
    obj_ids = tuple(sorted({o for t in tasks for o in t.obj_ids}))
    if runtime == "onnx" and pending and not str(checkpoint or "").endswith(".onnx"):
        from cornet.detector.infer import DEFAULT_CHECKPOINT
        from cornet.detector.onnx_graph import cached_export

        checkpoint = str(cached_export(checkpoint or DEFAULT_CHECKPOINT))  # once, not in every worker
    # Absolute paths: a Ray worker does not start in this directory.
    checkpoint = str(Path(checkpoint).resolve()) if checkpoint else None
    refiner = str(Path(refiner).resolve()) if refiner else None
    init = (str(Path(dataset.root).resolve()), dataset.split, checkpoint, obj_ids, device, runtime, refiner, jitter,
            mirrored_search, tuple(scales), depth, stop_when_clear)  # fmt: skip
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=len(tasks) - len(pending), unit="img", desc="eval", smoothing=0.05)
    with log.open("a") as stream:

        def record(entry: dict) -> None:
            stream.write(json.dumps(entry) + "\n")
            stream.flush()
            os.fsync(stream.fileno())
            done[(entry["scene_id"], entry["im_id"])] = entry
            if bar:
                bar.update(1)

        if pending:
            for entry in run_tasks(_run_task, pending, _init_worker, init, workers, ray):
                record(entry)
    if bar:
        bar.close()
    return [done[(t.scene_id, t.im_id)] for t in tasks]
