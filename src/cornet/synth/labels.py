"""Corner labels of a rendered image: projected control points, boxes, visibility, ordering.

For every 3D corner of every instance:

- ``points``: its 7 control points projected (7, 2), relabelled by the canonical ordering;
- ``box``: [x0, y0, x1, y1], the box of the 7 projected points grown by ``BOX_MARGIN`` of
  its larger side on every side (so a corner seen edge-on still gets a box around it);
- visibility: the apex is *occluded* when something is rendered more than
  ``depth_tolerance`` in front of it in the 3×3 pixels around it; ``visible_fraction`` is,
  within ``NEIGHBOURHOOD`` × (projected spacing) of the apex, the share of the instance's
  unoccluded silhouette that is visible (1 when nothing else covers it); the corner *faces*
  the camera when its outward direction points towards the camera.
- ``positive``: in the image, facing, not occluded, visible_fraction ≥ ``MIN_VISIBLE``, and
  projected spacing ≥ ``MIN_SPACING_PX`` pixels.

Canonical ordering: of the three cyclic relabellings {I, Σ1, Σ2} of the corner's axes, the
label uses the one whose first axis, projected (M1 − M0), points nearest to the image's up
direction (0, −1). It depends on the image only, so two views that look the same get the
same label, whatever order the 3D frame had.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cornet.corners import PERMUTATIONS, Corners
from cornet.geometry import Camera, Pose, project_points

BOX_MARGIN = 0.15
NEIGHBOURHOOD = 0.5
MIN_VISIBLE = 0.5
MIN_SPACING_PX = 4.0
FACING_COS = 0.1


@dataclass(frozen=True)
class CornerLabels:
    """Labels of the corners of one instance in one image.

    Attributes:
        corner_id: (N,) index into the model's corners.
        points: (N, 7, 2) projected control points in canonical order.
        sigma: (N,) which permutation (0 = I, 1 = Σ1, 2 = Σ2) of PERMUTATIONS gave it.
        box: (N, 4) [x0, y0, x1, y1].
        occluded: (N,) bool. facing: (N,) bool. visible_fraction: (N,) float.
        positive: (N,) bool, whether the detector must find it.
    """

    corner_id: np.ndarray
    points: np.ndarray
    sigma: np.ndarray
    box: np.ndarray
    occluded: np.ndarray
    facing: np.ndarray
    visible_fraction: np.ndarray
    positive: np.ndarray


def canonical_permutation(points_2d: np.ndarray) -> np.ndarray:
    """Index (*,) into PERMUTATIONS of the canonical ordering of projected corners (*, 7, 2)."""
    axes_2d = points_2d[..., 1:4, :] - points_2d[..., :1, :]  # projected a1, a2, a3
    norms = np.linalg.norm(axes_2d, axis=-1)
    upness = -axes_2d[..., 1] / np.maximum(norms, 1e-9)  # cos of the angle to (0, -1)
    # Relabelling by Σ_k makes axis k the first one: choose the most upward axis.
    return np.argmax(upness, axis=-1)


def apply_canonical(points_2d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relabel projected corners (N, 7, 2) canonically; returns (points, sigma index)."""
    sigma = canonical_permutation(points_2d)
    table = np.stack(PERMUTATIONS)[sigma]  # (N, 7)
    return np.take_along_axis(points_2d, table[..., None], axis=-2), sigma


def corner_boxes(points_2d: np.ndarray, margin: float = BOX_MARGIN) -> np.ndarray:
    """Boxes (N, 4) [x0, y0, x1, y1] around projected control points (N, 7, 2)."""
    lo, hi = points_2d.min(axis=-2), points_2d.max(axis=-2)
    grow = margin * np.max(hi - lo, axis=-1, keepdims=True)
    return np.concatenate([lo - grow, hi + grow], axis=-1)


def label_corners(
    corners: Corners,
    spacing: float,
    pose: Pose,
    camera: Camera,
    depth: np.ndarray,
    instance: np.ndarray,
    instance_index: int,
    silhouette: np.ndarray,
    depth_tolerance: float,
) -> CornerLabels:
    """Label the corners of one rendered instance.

    Args:
        corners: the model's corners.
        spacing: control-point spacing s (mm).
        pose: the instance's model-to-camera pose.
        camera: the image's camera.
        depth: (H, W) rendered depth of the whole scene, mm, 0 where empty.
        instance: (H, W) rendered instance index, -1 for background.
        instance_index: this instance's index in ``instance``.
        silhouette: (H, W) bool, this instance's unoccluded silhouette.
        depth_tolerance: mm; how far in front of the apex a surface must be to hide it.
    """
    n = len(corners)
    points_3d = pose.apply(corners.control_points(spacing))  # (N, 7, 3) camera frame
    in_front = np.all(points_3d[..., 2] > 1.0, axis=-1)
    points_2d = project_points(np.where(in_front[:, None, None], points_3d, 1.0), camera.K)
    points_2d, sigma = apply_canonical(points_2d)
    boxes = corner_boxes(points_2d)

    apex_cam = points_3d[:, 0]
    outward_cam = corners.outward @ pose.R.T
    to_camera = -apex_cam / np.maximum(np.linalg.norm(apex_cam, axis=1, keepdims=True), 1e-9)
    facing = np.sum(outward_cam * to_camera, axis=1) > FACING_COS

    height, width = depth.shape
    occluded = np.ones(n, bool)
    visible = np.zeros(n)
    spacing_px = np.linalg.norm(points_2d[:, 1:4] - points_2d[:, :1], axis=-1).mean(axis=1)
    for i in range(n):
        u, v = points_2d[i, 0]
        if not in_front[i] or not (0 <= u < width and 0 <= v < height):
            continue
        x, y = int(u), int(v)
        window = depth[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2]
        drawn = window[window > 0]
        occluded[i] = bool(np.any(drawn < apex_cam[i, 2] - depth_tolerance))
        radius = max(1.0, NEIGHBOURHOOD * spacing_px[i])
        r = int(np.ceil(radius))
        y0, y1, x0, x1 = max(y - r, 0), min(y + r + 1, height), max(x - r, 0), min(x + r + 1, width)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        disk = (xx + 0.5 - u) ** 2 + (yy + 0.5 - v) ** 2 <= radius**2
        full = silhouette[y0:y1, x0:x1] & disk
        seen = (instance[y0:y1, x0:x1] == instance_index) & full
        visible[i] = float(seen.sum()) / float(full.sum()) if full.any() else 0.0
    inside = (
        in_front
        & (points_2d[:, 0, 0] >= 0)
        & (points_2d[:, 0, 0] < width)
        & (points_2d[:, 0, 1] >= 0)
        & (points_2d[:, 0, 1] < height)
    )
    positive = inside & facing & ~occluded & (visible >= MIN_VISIBLE) & (spacing_px >= MIN_SPACING_PX)
    return CornerLabels(
        corner_id=np.arange(n),
        points=points_2d,
        sigma=sigma,
        box=boxes,
        occluded=occluded,
        facing=facing,
        visible_fraction=visible,
        positive=positive,
    )
