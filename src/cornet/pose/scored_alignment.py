"""Scored poses aligned to the measured depth before they are ranked.

A pose from the detected corners that is nearly right, some 10% of the diameter off, scores low
on every count the ranking multiplies (the image's edges, the colours either side of its
outline, the depth inside its silhouette): of one missed instance's 256 scored poses, the
three within 10% ranked 131st-184th. Aligned to the measured depth first, along its ray
and then by point-to-plane ICP from the surface its scoring tile already shows, such a pose
lands on the part and can be ranked for what it is.
"""

from __future__ import annotations

import numpy as np

from cornet.depth import backproject
from cornet.geometry import Camera, Pose
from cornet.mesh import CadModel
from cornet.pose.depth_refine import moved_in_depth
from cornet.pose.depth_score import window_depth
from cornet.pose.icp import icp_point_to_plane
from cornet.pose.score import ScoreWindows
from cornet.render import get_renderer

# Model points and ICP iterations of an alignment: it runs for every scored pose (up to 256
# a search), and a tenth of the diameter off needs no more to reach the part; the five best
# results are aligned again at full resolution after the search (depth_refine.rank_with_depth).
MAX_POINTS = 100
ICP_ITERATIONS = 5


def align_scored(
    model: CadModel,
    poses: list[Pose],
    windows: ScoreWindows,
    crop: tuple[int, int],
    depth: np.ndarray,
    camera: Camera,
    start_distance: float = 25.0,
    end_distance: float = 4.0,
    max_points: int = MAX_POINTS,
    iterations: int = ICP_ITERATIONS,
) -> list[Pose]:
    """Each of ``poses`` moved along its ray by the median difference between the measured
    ``depth`` (H, W) mm and its rendering in its score window (``windows``, a
    ``cornet.pose.score.ScoreWindows`` of ``crop``), then aligned by ICP from the surface
    visible in that window (at most ``max_points`` of it, ``iterations`` steps, the cut-off
    shrinking from ``start_distance`` to ``end_distance`` mm); a pose with too little of its
    surface measured stays as it is."""
    if not poses:
        return []
    tiles = get_renderer().render_depth_normal_tiles([model] * len(poses), poses, windows.cameras, precision="f4")
    measured_points = backproject(depth, camera)
    rng = np.random.default_rng(0)
    aligned = []
    for k, pose in enumerate(poses):
        tile = np.asarray(tiles[k], np.float32)
        rendered = tile[..., 3]
        measured = window_depth(depth, windows.origin[k], float(windows.scale[k]), crop)
        both = (rendered > 0) & (measured > 0)
        if both.sum() < 12:
            aligned.append(pose)
            continue
        start = moved_in_depth(pose, float(np.median(measured[both] - rendered[both])))
        seen = rendered > 0
        points = backproject(rendered, windows.cameras[k])[seen].astype(np.float64)
        normals = tile[..., :3][seen].astype(np.float64)
        if len(points) > max_points:
            keep = rng.choice(len(points), max_points, replace=False)
            points, normals = points[keep], normals[keep]
        # the tile shows the surface at the pose before the shift: its model-frame points are the same
        model_points = (points - pose.t) @ pose.R
        model_normals = normals @ pose.R
        result = icp_point_to_plane(model_points, model_normals, start, measured_points, camera, iterations,
                                    start_distance, end_distance)  # fmt: skip
        aligned.append(result.pose)
    return aligned
