"""Simulated corner detections with known noise: the pose search measured apart from the
detector (``bench/pose_noise.py`` and the pose tests).

A simulated detection is a CAD corner's 7 control points projected at the true pose, with
Gaussian noise (σ for the apex, another σ for the six other points), in one of the three
cyclic orderings chosen at random, as a detector that cannot tell them apart would give;
optionally a share of them in a mirrored ordering, as a detector unsure of a corner's
handedness gives (24% of the shipped detector's).
Outliers are detections where there is no corner: an apex anywhere in the image (or, as
most of a real detector's false detections are, on the object: its box) and arms in random
directions.
"""

from __future__ import annotations

import numpy as np

from cornet.corners import MIRRORED, PERMUTATIONS, Corners
from cornet.geometry import Camera, Pose, project
from cornet.mesh import CadModel


def facing_corners(corners: Corners, pose: Pose, cosine: float = 0.2) -> np.ndarray:
    """Indices of the corners whose outward direction faces the camera (cos of the angle to
    the line of sight above ``cosine``)."""
    apex_cam = pose.apply(corners.apex)
    toward = np.sum((corners.outward @ pose.R.T) * -apex_cam, axis=1)
    return np.flatnonzero(toward > cosine * np.linalg.norm(apex_cam, axis=1))


def noisy_detections(
    corners: Corners,
    chosen: np.ndarray,
    pose: Pose,
    camera: Camera,
    spacing: float,
    rng: np.random.Generator,
    apex_sigma: float,
    arm_sigma: float,
    mirrored: float = 0.0,
) -> np.ndarray:
    """(N, 7, 2) detections of the ``chosen`` corners: projected, noisy, randomly ordered
    (a share ``mirrored`` of them in one of the mirrored orders)."""
    points = project(corners.control_points(spacing)[chosen], pose, camera)
    sigma = np.array([apex_sigma] + [arm_sigma] * 6)[None, :, None]
    points = points + rng.normal(0.0, 1.0, points.shape) * sigma
    if not len(points):
        return points
    orders = [(MIRRORED if mirrored and rng.random() < mirrored else PERMUTATIONS)[rng.integers(3)] for _ in points]
    return np.stack([d[order] for d, order in zip(points, orders, strict=True)])


def outlier_detections(
    camera: Camera,
    count: int,
    rng: np.random.Generator,
    spread: float = 25.0,
    region: tuple[float, float, float, float] | None = None,
) -> np.ndarray:
    """(count, 7, 2) detections of no corner: apexes uniform over ``region`` ([x0, y0, x1, y1]
    pixels; default the image less a 40 px margin), the other points scattered around them by
    ``spread`` px."""
    margin = 40.0
    x0, y0, x1, y1 = region if region is not None else (margin, margin, camera.width - margin, camera.height - margin)
    apex = rng.uniform([x0, y0], [x1, y1], (count, 1, 2))
    return apex + rng.normal(0.0, spread, (count, 7, 2))


def object_box(model: CadModel, pose: Pose, camera: Camera) -> tuple[float, float, float, float]:
    """[x0, y0, x1, y1] pixels around the projection of the model's bounding box, within the image."""
    uv = project(model.bbox_corners(), pose, camera)
    lo = np.clip(uv.min(axis=0), 0, [camera.width - 1, camera.height - 1])
    hi = np.clip(uv.max(axis=0), lo + 1, [camera.width, camera.height])
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
