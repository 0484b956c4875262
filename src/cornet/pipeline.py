"""The whole path for one image: corners detected once, then poses for each target object,
aligned to the depth image and ranked by it where one is given (``cornet.pose.depth_refine``).

``run_image`` is a pure function of (image, camera, targets, detector weights) → poses, so
evaluation maps it over images in a process pool (or a cluster engine) unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cornet.corners import Corners, extract_corners
from cornet.depth import check_depth
from cornet.detector.infer import Detections, Detector
from cornet.errors import CornetError
from cornet.geometry import Camera
from cornet.mesh import CadModel
from cornet.pose import PoseHypothesis, PoseSettings, StageTimes, estimate_poses
from cornet.pose.depth_refine import DepthSettings, rank_with_depth
from cornet.pose.score import image_gradients

# Detections the pose search is given, best-scored first: all the shipped detector returns
# (DetectorConfig.detections_per_image). In the rendered protocol's cluttered scenes it returns
# more than 60 in nine images of ten, the 61st scoring 0.67 (median); at 100 instead of 60 the
# protocol detected 47.4 ± 0.5% of the instances against 43.5 ± 1.2%, AR 0.210 ± 0.006 against
# 0.187 ± 0.004 (scripts/tless_protocol.py --repeats 3), for 1.69 s a search against 1.33 s.
MAX_DETECTIONS = 100


@dataclass(frozen=True)
class Target:
    """An object to find: its id, CAD model and 3D corners."""

    obj_id: int
    model: CadModel
    corners: Corners

    @staticmethod
    def from_model(obj_id: int, model: CadModel) -> Target:
        return Target(obj_id, model, extract_corners(model))


@dataclass
class ImageResult:
    detections: Detections
    poses: dict[int, list[PoseHypothesis]]
    detection_seconds: float
    pose_seconds: dict[int, float] = field(default_factory=dict)
    stages: dict[int, StageTimes] = field(default_factory=dict)

    @property
    def seconds(self) -> float:
        return self.detection_seconds + sum(self.pose_seconds.values())


def run_image(
    image: np.ndarray,
    camera: Camera,
    targets: list[Target],
    detector: Detector | None = None,
    detections: Detections | None = None,
    settings: PoseSettings | None = None,
    max_detections: int = MAX_DETECTIONS,
    depth: np.ndarray | None = None,
    depth_settings: DepthSettings | None = None,
) -> ImageResult:
    """Detect corners (unless ``detections`` are given) and estimate each target's poses from
    the ``max_detections`` best-scored detections; with ``depth`` (H, W) mm of the same camera
    (0 where none; ``cornet.depth.read_depth``), align them to it and rank them by it.
    ``settings.time_budget`` holds for each target's search and alignment together."""
    camera.check_image(image)
    if depth is not None:
        check_depth(depth, camera)
    start = time.perf_counter()
    if detections is None:
        if detector is None:
            raise CornetError("run_image needs a detector or detections")
        detections = detector.detect(image)
    detection_seconds = time.perf_counter() - start
    if settings is None:
        settings = PoseSettings.for_detector(detector) if detector else PoseSettings()
    best = np.argsort(-np.asarray(detections.scores), kind="stable")[:max_detections]  # given ones may be unsorted
    chosen = Detections(detections.boxes[best], detections.scores[best], detections.points[best])
    result = ImageResult(chosen, {}, detection_seconds)
    gradient = image_gradients(image) if targets else None
    for target in targets:
        stages = StageTimes()
        start = time.perf_counter()
        result.poses[target.obj_id] = estimate_poses(
            target.model, target.corners, chosen.points, image, camera, settings, stages, gradient, chosen.scores,
            depth, depth_settings,
        )  # fmt: skip
        budget = settings.time_budget
        if depth is not None and budget is not None and time.perf_counter() - start >= budget:
            stages.stop = "time budget"  # the alignment to the depth is left out too
        elif depth is not None:
            begin = time.perf_counter()
            result.poses[target.obj_id] = rank_with_depth(
                result.poses[target.obj_id], target.model, image, camera, depth, settings, depth_settings, gradient
            )
            stages.depth = time.perf_counter() - begin
        result.pose_seconds[target.obj_id] = time.perf_counter() - start
        result.stages[target.obj_id] = stages
    return result
