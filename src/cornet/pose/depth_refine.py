"""Depth in the pose search: where the camera measured depth, poses are ranked by how well
they agree with it and aligned to it.

- **In the search** (``estimate_poses(..., depth=...)``): every scored pose's depth, rendered
  in its score window, is compared with the measured depth there (``window_agreements``,
  ``depth_score.depth_agreement``), and each ranking of the search is multiplied by the
  agreement ** ``exponent``: the poses refined against the image, restarted and returned are
  those the depth supports.
  Before that, every scored pose is aligned to the depth from its score window
  (``align_scored``: ``cornet.pose.scored_alignment``), its alignment kept where it ranks higher.
- **After it** (``rank_with_depth``), for each returned pose, best first: the ``refine_top``
  best are aligned to the measured points, first along their ray by the median depth
  difference in their silhouette, then by point-to-plane ICP (``icp.icp_point_to_plane``)
  from their visible surface, twice (the surface rendered again at the first alignment's end),
  each kept where it agrees better with the depth at full resolution; all are ranked again by
  their confidence with this agreement in place of the search's, and a pose that the alignment
  brought onto a better one's (within ``PoseSettings.cluster_*``) is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cornet.depth import backproject
from cornet.geometry import Camera, Pose, poses_near
from cornet.mesh import CadModel
from cornet.pose.depth_score import MIN_SEEN, depth_agreement, window_agreement
from cornet.pose.icp import icp_point_to_plane
from cornet.pose.score import score_poses
from cornet.pose.separation import separations
from cornet.render import get_renderer


@dataclass(frozen=True)
class DepthSettings:
    """The depth stage's settings; each comment gives the reason."""

    # A measured depth within this of the rendered one agrees (mm): above a structured-light
    # camera's noise at 1.5 m (about 4 mm), below a pose 5% too far at 0.3 m (15 mm).
    tolerance: float = 10.0
    min_seen: float = MIN_SEEN
    # Results aligned by ICP, best first: with the depth in its ranking, the search's first few
    # hold the true pose where any does; each alignment costs four renderings.
    refine_top: int = 5
    icp_iterations: int = 20
    # ICP's cut-off, from (mm) and to (× the tolerance): the search's poses are some
    # millimetres off once moved along their ray; at the end only the part's own surface pairs.
    icp_start_distance: float = 25.0
    icp_end_fraction: float = 0.4
    # Model points aligned at most: a thousand pin six parameters; more only cost time.
    max_points: int = 1000
    exponent: float = 1.0
    # Pixels around a pose's projected bounding box in which the measured depth is read.
    margin_px: int = 12
    # Every scored pose aligned to the depth in the search, before it is ranked
    # (cornet.pose.scored_alignment): a pose a tenth of the diameter off ranks low until then.
    align_scored: bool = True

    def __post_init__(self) -> None:
        if not self.tolerance > 0:
            raise ValueError(f"depth tolerance must be > 0 mm, got {self.tolerance}")
        if self.refine_top < 0:
            raise ValueError(f"refine_top must be 0 or more, got {self.refine_top}")


@dataclass(frozen=True)
class _Window:
    camera: Camera  # the image's camera cropped to the window
    measured: np.ndarray  # (h, w) mm


def _window(model: CadModel, pose: Pose, camera: Camera, depth: np.ndarray, margin: int) -> _Window | None:
    """The window of the image around ``pose``'s projected bounding box, or None where it
    falls outside the image or the pose is behind the camera."""
    corners = pose.apply(model.bbox_corners())
    if np.any(corners[:, 2] <= 1.0):
        return None
    uv = corners[:, :2] / corners[:, 2:] * [camera.fx, camera.fy] + [camera.cx, camera.cy]
    x0, y0 = np.floor(uv.min(axis=0)).astype(int) - margin
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + margin
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width), min(y1, camera.height)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return _Window(camera.crop(x0, y0, x1 - x0, y1 - y0), depth[y0:y1, x0:x1])


def _rendered(
    model: CadModel, pose: Pose, camera: Camera, depth: np.ndarray, settings: DepthSettings
) -> tuple[_Window, np.ndarray, np.ndarray] | None:
    """``pose``'s window (``_window``), its rendered depth (h, w) mm and normals (h, w, 3)
    there, or None where it has no window."""
    window = _window(model, pose, camera, depth, settings.margin_px)
    if window is None:
        return None
    rendered, normals = get_renderer().render_depth_normals([model], [pose], [window.camera])
    return window, rendered[0], normals[0]


def window_agreements(
    model: CadModel, poses: list[Pose], windows, crop: tuple[int, int], depth: np.ndarray, settings: DepthSettings
) -> np.ndarray:
    """The depth agreement (N,) of each of ``poses`` in its score window (``windows``, a
    ``cornet.pose.score.ScoreWindows`` of ``crop``), along its ray: what
    ``score_poses_with_depth`` gives beside the scores, for poses scored without it."""
    if not poses:
        return np.zeros(0)
    tiles = get_renderer().render_depth_normal_tiles([model] * len(poses), poses, windows.cameras, precision="f2")
    return np.array([
        window_agreement(tile[..., 3].astype(np.float32), depth, windows.origin[k], float(windows.scale[k]), crop,
                         settings.tolerance, settings.min_seen)
        for k, tile in enumerate(tiles)
    ])  # fmt: skip


def align_to_depth(
    model: CadModel,
    pose: Pose,
    camera: Camera,
    depth: np.ndarray,
    settings: DepthSettings | None = None,
    rng: np.random.Generator | None = None,
    measured_points: np.ndarray | None = None,
) -> tuple[Pose, float, float]:
    """Align ``model``'s surface visible at ``pose`` to the ``depth`` image (H, W) mm of
    ``camera``: first along the pose's ray by the median depth difference in its silhouette
    (the colour search's poses err most in depth), then by ICP, twice; returns (the pose
    kept, its agreement, the agreement of ``pose``): the aligned pose where it agrees better.

    ``measured_points``: ``backproject(depth, camera)`` where the caller aligns several poses."""
    settings = settings or DepthSettings()
    rng = rng or np.random.default_rng(0)
    start = _rendered(model, pose, camera, depth, settings)
    if start is None:
        return pose, 0.0, 0.0
    window, rendered, _ = start
    before, _ = depth_agreement(rendered, window.measured, settings.tolerance, settings.min_seen)
    if measured_points is None:
        measured_points = backproject(depth, camera)
    both = (rendered > 0) & (window.measured > 0)
    if both.sum() < 6:
        return pose, before, before
    current = moved_in_depth(pose, float(np.median(window.measured[both] - rendered[both])))
    for _ in range(2):  # the second from the surface visible at the first one's end
        view = _rendered(model, current, camera, depth, settings)
        if view is None:
            return pose, before, before
        window, rendered, normals = view
        seen = rendered > 0
        if seen.sum() < 6:
            return pose, before, before
        points = backproject(rendered, window.camera)[seen].astype(np.float64)
        turned = normals[seen].astype(np.float64)
        if len(points) > settings.max_points:
            keep = rng.choice(len(points), settings.max_points, replace=False)
            points, turned = points[keep], turned[keep]
        model_points = (points - current.t) @ current.R  # camera frame -> model frame
        model_normals = turned @ current.R
        current = icp_point_to_plane(
            model_points, model_normals, current, measured_points, camera, settings.icp_iterations,
            settings.icp_start_distance, settings.icp_end_fraction * settings.tolerance,
        ).pose  # fmt: skip
    after = _agreement(model, current, camera, depth, settings)  # 0 where it left the image
    if after > before:
        return current, after, before
    return pose, before, before


def moved_in_depth(pose: Pose, shift: float) -> Pose:
    """``pose`` moved along the ray through its origin so that its depth changes by ``shift`` mm:
    the same place in the image, nearer or farther."""
    z = float(pose.t[2])
    return Pose(pose.R, pose.t * (z + shift) / z) if z > 0 and z + shift > 1.0 else pose


def rank_with_depth(
    hypotheses: list,
    model: CadModel,
    image: np.ndarray,
    camera: Camera,
    depth: np.ndarray,
    pose_settings,
    settings: DepthSettings | None = None,
    gradient: np.ndarray | None = None,
) -> list:
    """The depth stage after the search (module docstring) over ``hypotheses``
    (``PoseHypothesis``, best first) of ``model`` in ``image`` (RGB) and ``depth`` (mm):
    each returned with its ``depth_agreement``, an aligned one scored against the image again,
    all ranked by score × support × separation ** ``pose_settings.separation_exponent`` ×
    agreement ** ``settings.exponent`` (``pose_settings``: the search's ``PoseSettings``)."""
    settings = settings or DepthSettings()
    rng = np.random.default_rng(0)  # the same points sampled for the same input
    measured_points = backproject(depth, camera)
    poses, agreements = [], []
    for rank, hypothesis in enumerate(hypotheses):
        if rank < settings.refine_top:
            pose, agreement, _ = align_to_depth(model, hypothesis.pose, camera, depth, settings, rng, measured_points)
        else:
            pose, agreement = hypothesis.pose, _agreement(model, hypothesis.pose, camera, depth, settings)
        poses.append(pose)
        agreements.append(agreement)
    moved = [k for k, h in enumerate(hypotheses) if poses[k] is not h.pose]
    scores = [h.score for h in hypotheses]
    colours = [h.separation for h in hypotheses]
    if moved:  # scored against the image where the depth moved them
        scoring_model = model.simplified(pose_settings.score_mesh_cell * model.diameter)
        crop = pose_settings.score_crop
        new_scores, masks, windows = score_poses(scoring_model, [poses[k] for k in moved], image, camera, crop,
                                                 pose_settings.orientation_score, gradient)  # fmt: skip
        for k, score, colour in zip(moved, new_scores, separations(image, masks, windows, crop), strict=True):
            scores[k], colours[k] = float(score), float(colour)
    scored = [
        replace(h, pose=poses[k], score=scores[k], separation=colours[k], depth_agreement=agreements[k],
                confidence=scores[k] * h.support * colours[k] ** pose_settings.separation_exponent
                * agreements[k] ** settings.exponent)
        for k, h in enumerate(hypotheses)
    ]  # fmt: skip
    scored.sort(key=lambda h: -h.confidence)
    kept: list = []
    reach = (pose_settings.cluster_angle_deg, pose_settings.cluster_distance * model.diameter)
    for hypothesis in scored:
        if not any(poses_near(hypothesis.pose, other.pose, *reach) for other in kept):
            kept.append(hypothesis)
    return kept


def _agreement(model: CadModel, pose: Pose, camera: Camera, depth: np.ndarray, settings: DepthSettings) -> float:
    """``pose``'s depth agreement in its window at full resolution; 0 where it has none."""
    view = _rendered(model, pose, camera, depth, settings)
    if view is None:
        return 0.0
    window, rendered, _ = view
    return depth_agreement(rendered, window.measured, settings.tolerance, settings.min_seen)[0]
