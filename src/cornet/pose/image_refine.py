"""Refinement of a pose against the image itself: the model's rendered outline is pulled
onto the image's edges (RAPID-style correspondence lines).

One round, at the current pose:

1. the model is rendered (depth and camera-frame normals) in a window around its
   projection; its outline pixels (and, if asked, sharp creases) are sampled, each
   back-projected to a model point X_i and given the 2D direction n_i across its edge;
2. along the correspondence line u_i + s·n_i, s ∈ [−r, r] pixels, the image edge that runs
   along the model's edge is sought: the largest |g_I · n_i| (g_I the smoothed image
   gradient of ``cornet.pose.score.image_gradients``), weighted by a broad Gaussian in s
   and located to a sub-pixel by a parabola; lines without a clear edge are left out.
   Where the object's colours and the background's differ, the outline is placed instead
   where the colours along the line turn from the background's to the object's (the two
   colour histograms gathered from the lines' two halves, as region-based trackers such
   as RBOT and SRT3D do), then on the strongest edge within a pixel or two of that: a
   strong edge inside the object (a crease between a lit face and a dark one) no longer
   passes for its outline;
3. Gauss–Newton on the point-to-line distances n_i · (π(R X_i + t) − y_i), y_i = u_i + s_i n_i,
   with Huber weights, over a 6-DOF twist of the pose.

Rounds go from a wide search range to a narrow one (``ImageRefineSettings.search_px``), so
a pose several degrees and centimetres off first moves as a whole, then settles; the rounds
run twice over (``ImageRefineSettings.passes``). The poses
refined for one image go through the rounds in step (:func:`refine_poses_to_image`); a
round may reproject the samples of the last rendering instead of rendering again, where
the pose has hardly moved the camera around the model (``ImageRefineSettings.rerender_deg``).

Edges fix a pose's depth only weakly (a millimetre of depth moves an outline by a fraction
of a pixel), so a refined pose can drift where the image has misleading edges:
:func:`refine_where_better` keeps a refined pose only where the gradient score
(``cornet.pose.score``) says the image agrees better with it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from cornet.corners import Corners
from cornet.errors import CornetError
from cornet.geometry import Camera, Pose, project, project_points, twist_jacobian
from cornet.mesh import CadModel
from cornet.pose.refinement_memo import Refinement, RefinementMemo
from cornet.pose.score import (
    ScoreWindows,
    occupied_box,
    score_poses,
    score_windows,
    strongest_gradient,
    strongest_gradient_at,
)
from cornet.pose.simulate import facing_corners
from cornet.render import get_renderer
from cornet.threads import get_threads, thread_map


@dataclass(frozen=True)
class ImageRefineSettings:
    """The refinement against the image's edges. Each comment gives the reason; the
    measurements behind the values are in docs/pose_settings.md."""

    search_px: tuple[float, ...] = (32.0, 24.0, 16.0, 10.0, 6.0, 4.0)  # half-length of the lines per round
    # The rounds of ``search_px`` run this many times over: from 10% of the diameter off, one
    # pass often ends with part of the outline beyond the narrow last rounds' reach.
    passes: int = 2
    crop: tuple[int, int] = (240, 180)  # rendering window, pixels (the model is scaled to fit)
    max_points: int = 300  # correspondence lines per round
    huber_px: float = 2.0
    # Gauss–Newton steps on one set of correspondences: one left poses short of the edges;
    # the rendering, not the step, is the cost.
    steps_per_round: int = 3
    # A rendering's outline samples serve the next rounds until the camera, seen from the
    # model, has moved by more than this (degrees; 0: every round renders): the outline
    # depends on the camera's centre in the model's frame alone, and rendering is half a
    # round's cost. Beyond ~2° the refinement drifts in depth.
    rerender_deg: float = 1.0
    # Poses refined together that have come within this angle (degrees) and distance (mm) of
    # one refined before them follow it from there on (one rendering and one set of lines for
    # both). None: each pose to its own end.
    merge_within: tuple[float, float] | None = (0.5, 1.0)
    min_lines: int = 12  # fewer usable lines than this: stop (the pose is left as it is)
    # Lines whose two sides' colours separate by at least this are placed by colour
    # (search_outline_by_colour), so a crease inside the object does not pass for its
    # outline; None: by the image's gradient alone.
    colour_contrast: float | None = 0.3
    # The least noise (σ, pixels) assumed of the detected corners, apexes and other control
    # points, whatever their residuals say: RANSAC keeps the detections its pose fits best, so
    # residuals understate a detector's noise. The shipped detector's on unseen objects; a
    # more precise detector should say so, since precise corners hold a pose's depth.
    corner_noise_px: tuple[float, float] = (3.5, 9.7)
    # A refinement whose score beats its start's by more than this is kept whatever the
    # corners say (None: the corners always decide): a wrong start's corners are chance
    # matches that the truth explains less well. The depth restarts stay the corners' to
    # refuse: depth is what edges hardly fix.
    image_overrules_corners_by: float | None = 0.2
    # The passes after the first go on only from this many poses, those whose first pass
    # scored best (None: every pose through every pass; refine_where_better alone). 12 of the
    # full searches' 36 saved 8-9% of the time and lost a scene in 60 (pose_settings.md).
    later_passes_top: int | None = None

    def __post_init__(self) -> None:
        if self.passes < 1:
            raise CornetError(f"ImageRefineSettings.passes must be 1 or more, got {self.passes}")
        if self.later_passes_top is not None and self.later_passes_top < 1:
            raise CornetError(f"ImageRefineSettings.later_passes_top must be 1 or more (or None), "
                              f"got {self.later_passes_top}")  # fmt: skip
        margin = self.image_overrules_corners_by
        if margin is not None and not 0 <= margin < np.inf:  # NaN too
            raise CornetError(
                f"ImageRefineSettings.image_overrules_corners_by must be 0 or more and finite (or None), got {margin}"
            )

    @property
    def rounds(self) -> tuple[float, ...]:
        """The half-lengths of the lines of every round, in order (pixels)."""
        return self.search_px * self.passes


@dataclass(frozen=True)
class ContourPoints:
    """Edge samples of a rendering: model points (N, 3), their image position (N, 2), the
    unit direction across the edge (N, 2; on the outline, into the object), full-image
    pixels, and how far inside the edge each sample lies along that direction (N,): an
    outline sample is the centre of the object's outermost pixel, half a (window) pixel
    inside the image edge; and how far the rendering runs on from each sample along its
    direction before it leaves the object (N,; full-image pixels, at most
    ``_THICKNESS_WINDOW_PX`` window pixels): a thin part (a pin) ends within the line.
    ``normal_tips`` (N, 3) are the model points a pixel along each direction, at its
    sample's depth: what turns the directions with the pose (:meth:`moved`)."""

    model_points: np.ndarray
    image_points: np.ndarray
    normals: np.ndarray
    inset: np.ndarray
    thickness: np.ndarray
    normal_tips: np.ndarray

    @staticmethod
    def empty() -> ContourPoints:
        nowhere = np.zeros((0, 3))
        return ContourPoints(nowhere, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0), nowhere)

    def moved(self, pose: Pose, camera: Camera) -> ContourPoints:
        """The same model points seen at a nearby ``pose``: reprojected, their directions
        turned with them."""
        image_points = project(self.model_points, pose, camera)
        normals = project(self.normal_tips, pose, camera) - image_points
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        return ContourPoints(self.model_points, image_points, normals, self.inset, self.thickness, self.normal_tips)


def contour_points(
    model: CadModel, pose: Pose, camera: Camera, crop: tuple[int, int], max_points: int, sharp_crease: float = np.inf
) -> ContourPoints:
    """Sample the outline of ``model`` rendered at ``pose``, and the creases whose normals
    turn by more than ``sharp_crease`` (Sobel magnitude of the normals; none by default)."""
    return contour_points_at(model, [pose], camera, crop, max_points, sharp_crease)[0]


def contour_points_at(
    model: CadModel,
    poses: list[Pose],
    camera: Camera,
    crop: tuple[int, int],
    max_points: int,
    sharp_crease: float = np.inf,
) -> list[ContourPoints]:
    """:func:`contour_points` at each of ``poses``, rendered together: one framebuffer's
    tiles and one read for all."""
    return thread_map(lambda sample: sample(), _rendered_outlines(model, poses, camera, crop, max_points, sharp_crease))


def _rendered_outlines(
    model: CadModel, poses: list[Pose], camera: Camera, crop: tuple[int, int], max_points: int, sharp_crease: float
) -> list[Callable[[], ContourPoints]]:
    """The renderings of :func:`contour_points_at`, each with the sampling of its outline
    left to do (in any thread: each copies its own tile out of the framebuffer's pixels)."""
    if not poses:
        return []
    windows = score_windows(model, poses, camera, crop)
    tiles = get_renderer().render_depth_normal_tiles([model] * len(poses), poses, windows.cameras)

    def sample(k: int) -> ContourPoints:
        tile = np.ascontiguousarray(tiles[k])
        return _contour_points(tile[..., 3], tile[..., :3], windows.cameras[k], windows.scale[k], poses[k], camera,
                               max_points, sharp_crease)  # fmt: skip

    return [functools.partial(sample, k) for k in range(len(poses))]


def _contour_points(
    depth: np.ndarray,
    normals: np.ndarray,
    window: Camera,
    scale: float,
    pose: Pose,
    camera: Camera,
    max_points: int,
    sharp_crease: float,
) -> ContourPoints:
    """The samples of one rendering: depth (h, w) mm and normals (h, w, 3) of ``window``, a
    crop of ``camera`` magnified by ``scale``."""
    # Edge pixels on the object's side, where the depth gives the model point: the outline
    # and sharp creases (normals turning by more than ~40° across a pixel), not the soft
    # shading of fillets, whose image edges are weak and shifted. All of it on the object's
    # box: its margin holds every edge pixel's 3 × 3 neighbours, and the window's border
    # where the box reaches it, so the gradients there are those of the whole window.
    occupied = depth > 0
    box = occupied_box(occupied)
    if box is None:
        return ContourPoints.empty()
    inside = occupied[box]
    silhouette = inside.astype(np.float32)
    channels = np.concatenate([normals[box], 2.0 * silhouette[..., None]], axis=2)
    outline = np.hypot(*strongest_gradient(2.0 * silhouette)) > 1.0
    edges = outline.copy()
    if np.isfinite(sharp_crease):  # creases need every pixel's gradient
        edges |= np.hypot(*strongest_gradient(channels)) > sharp_crease
    ys, xs = np.nonzero(edges & inside)
    if len(xs) == 0:
        return ContourPoints.empty()
    if len(xs) > max_points:  # evenly along the pixel list: deterministic, spread over the outline
        keep = np.linspace(0, len(xs) - 1, max_points).round().astype(int)
        ys, xs = ys[keep], xs[keep]
    direction = np.stack(strongest_gradient_at(channels, ys, xs), axis=1).astype(np.float64)
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    thickness = _thickness(inside, xs, ys, direction) / scale  # beyond the box, nothing is the object's
    inset = np.where(outline[ys, xs], 0.5 / scale, 0.0)
    ys, xs = ys + box[0].start, xs + box[1].start
    z = depth[ys, xs].astype(np.float64)
    pixels = np.stack([xs, ys], axis=1).astype(np.float64)
    model_points, normal_tips = (_back_project(p, z, window, pose) for p in (pixels, pixels + direction))
    return ContourPoints(model_points, project(model_points, pose, camera), direction, inset, thickness, normal_tips)


def _back_project(pixels: np.ndarray, depth: np.ndarray, camera: Camera, pose: Pose) -> np.ndarray:
    """(N, 3) model points seen at ``pixels`` (N, 2) of ``camera`` at ``depth`` (N,) mm."""
    rays = np.linalg.solve(camera.K, np.vstack([pixels.T, np.ones(len(pixels))]))  # (3, N)
    return ((rays * depth).T - pose.t) @ pose.R  # R^T (X_cam − t), row-wise


def view_change(model: CadModel, rendered: Pose, pose: Pose) -> float:
    """How far (radians, seen from the model's centre) the camera's centre in the model's
    frame lies at ``pose`` from where it lay at ``rendered``: what decides whether the
    model's outline still runs where it ran."""
    centre = np.mean(model.bounding_box, axis=0)
    before, after = (-(p.R.T @ p.t) - centre for p in (rendered, pose))
    return float(np.linalg.norm(after - before) / max(np.linalg.norm(before), 1e-12))


_THICKNESS_WINDOW_PX = 48


def _pixels_along(
    array: np.ndarray, points: np.ndarray, directions: np.ndarray, steps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``array``'s (h, w, ...) values at the pixels nearest points (N, 2) + s · directions (N, 2),
    s in ``steps`` (S,): (N, S, ...), and which of those pixels lie in it, (N, S) bool (outside,
    the value is the nearest border pixel's)."""
    pixels = steps[None, :, None] * directions[:, None, :]  # (N, S, 2); in place from here: many lines, long
    pixels += points[:, None, :]
    pixels = np.rint(pixels, out=pixels).astype(np.float32)
    height, width = array.shape[:2]
    within = (pixels[..., 0] >= 0) & (pixels[..., 0] < width) & (pixels[..., 1] >= 0) & (pixels[..., 1] < height)
    return _gather(array, pixels), within


def _gather(array: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """``array``'s (h, w, ...) values at the whole pixels (N, S, 2) (x, y), the nearest border
    pixel's beyond it: a gather by cv2.remap, half the time of numpy's fancy indexing."""
    values = np.zeros((*pixels.shape[:2], *array.shape[2:]), array.dtype)
    if values.size == 0:
        return values
    source = array.view(np.uint8) if array.dtype == bool else array
    for rows in np.array_split(np.arange(len(pixels)), -(-len(pixels) // 30000)):  # remap's maps: < 2^15 rows
        chunk = pixels[rows]
        gathered = cv2.remap(source, chunk[..., 0], chunk[..., 1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        values[rows] = gathered.view(bool) if array.dtype == bool else gathered
    return values


def _thickness(mask: np.ndarray, xs: np.ndarray, ys: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N,) pixels from each (xs, ys) along ``directions`` (N, 2) to the first pixel outside
    ``mask`` (h, w) (``_THICKNESS_WINDOW_PX`` where there is none that near)."""
    steps = np.arange(1, _THICKNESS_WINDOW_PX + 1)
    values, within = _pixels_along(mask, np.stack([xs, ys], axis=1), directions, steps)
    leaves = ~(within & values)
    return np.where(leaves.any(axis=1), steps[np.argmax(leaves, axis=1)], _THICKNESS_WINDOW_PX).astype(np.float64)


def search_edges(
    gradient: np.ndarray, image_points: np.ndarray, normals: np.ndarray, half_range: float
) -> tuple[np.ndarray, np.ndarray]:
    """Along each line u_i + s·n_i, |s| ≤ half_range, the offset of the strongest image edge
    running across n_i, and its strength.

    Args:
        gradient: (H, W, 2) image gradient (gx, gy).
        image_points: (N, 2); normals: (N, 2) unit.

    Returns:
        offsets (N,) pixels and strengths (N,) (|g · n| at the edge, 0 where none).
    """
    steps = np.arange(-np.ceil(half_range), np.ceil(half_range) + 1)
    positions = steps[None, :, None] * normals[:, None, :]  # (N, S, 2)
    positions += image_points[:, None, :]
    positions = positions.astype(np.float32)
    sampled = cv2.remap(
        np.asarray(gradient, dtype=np.float32),  # no copy of the whole image's gradient per call
        positions[..., 0],
        positions[..., 1],
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )  # (N, S, 2)
    response = np.abs(np.einsum("nsk,nk->ns", sampled, normals))
    prior = np.exp(-0.5 * (steps / max(half_range, 1.0)) ** 2)  # nearer edges win between equals
    best = np.argmax(response * prior[None], axis=1)
    rows = np.arange(len(best))
    strength = response[rows, best]
    # Sub-pixel: the vertex of the parabola through the best sample and its neighbours.
    inner = (best > 0) & (best < len(steps) - 1)
    left = response[rows, np.maximum(best - 1, 0)]
    right = response[rows, np.minimum(best + 1, len(steps) - 1)]
    curvature = left - 2 * strength + right
    shift = np.where(inner & (curvature < 0), 0.5 * (left - right) / np.where(curvature < 0, curvature, -1), 0.0)
    # At the ends of the line the edge may lie beyond it: no evidence.
    strength = np.where(inner, strength, 0.0)
    return steps[best] + np.clip(shift, -0.5, 0.5), strength


_COLOUR_BINS = 8  # per RGB channel: a few thousand samples per round fill 512 bins
COLOUR_BIN_COUNT = _COLOUR_BINS**3  # the bins of colour_bins
_CONTRAST_PX = 6  # how far either side of a split its colours are compared
# Object probabilities within this of 0.5 count as 0.5. Without it (or at 0.15) the outline of
# a grey part on a background with grey patches was placed on the patches' edges, 2.5 mm off in
# depth with precise corners (tests/test_pose.py); 0.25 costs 4 of 41 returns from 15° and 10%
# off on bench/pose_noise.py's scenes.
_AMBIGUOUS = 0.25


def colour_bins(image: np.ndarray) -> np.ndarray:
    """(...) each colour's bin in a histogram of ``_COLOUR_BINS`` per RGB channel, from (..., 3) RGB uint8."""
    quantised = (np.asarray(image, dtype=np.int32) * _COLOUR_BINS) // 256
    return (quantised[..., 0] * _COLOUR_BINS + quantised[..., 1]) * _COLOUR_BINS + quantised[..., 2]


def search_outline_by_colour(
    image: np.ndarray,
    gradient: np.ndarray,
    image_points: np.ndarray,
    normals: np.ndarray,
    half_range: float,
    thickness: np.ndarray | None = None,
    snap_px: float = 2.0,
    groups: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Along each line u_i + s·n_i, |s| ≤ half_range, n_i pointing into the object (as
    :func:`contour_points` gives them), the offset where the colours turn from the
    background's to the object's, and how clearly they do.

    The object's colour histogram is gathered from the lines' inner halves (s > 0, up to
    ``thickness``), the background's from their outer halves; each line is split where that
    explains its colours best (background before, object after), and the split moved onto
    the strongest image edge within ``snap_px`` of it, where there is one.

    Args:
        image: (H, W, 3) RGB uint8; gradient: (H, W, 2) its ``image_gradients``.
        image_points: (N, 2); normals: (N, 2) unit.
        thickness: (N,) pixels from each point to the object's far side along its line
            (``ContourPoints.thickness``); None: the object fills each inner half.
        groups: (N,) int ≥ 0, which outline each line belongs to (the lines of several poses
            searched at once): each group's colours are gathered apart. None: one group.

    Returns:
        offsets (N,) pixels, and contrasts (N,) in [0, 1]: the mean probability of the
        object's colours over a few pixels inside the split, less that outside (0 for a
        line that leaves the image).
    """
    steps = np.arange(-np.ceil(half_range), np.ceil(half_range) + 1)
    colours, in_image = _pixels_along(image, image_points, normals, steps)  # (N, S, 3)
    seen = in_image
    if thickness is not None:  # beyond its far side, a thin part's line is background again
        seen = seen & (steps[None] <= thickness[:, None])
    size = COLOUR_BIN_COUNT
    groups = np.zeros(len(image_points), int) if groups is None else np.asarray(groups)
    count = int(groups.max(initial=0)) + 1
    bins = colour_bins(colours) + size * groups[:, None]  # (N, S), each group's bins apart

    def histogram(where: np.ndarray) -> np.ndarray:
        counts = np.bincount(bins[where], minlength=count * size).reshape(count, size) + 1.0  # no colour impossible
        return (counts / counts.sum(axis=1, keepdims=True)).ravel()

    inside, outside = histogram(seen & (steps > 0))[bins], histogram(seen & (steps < 0))[bins]
    p_object = np.where(seen, np.clip(inside / (inside + outside), 0.01, 0.99), 0.5)  # (N, S)
    # Colours both histograms hold (a grey background behind a grey part) say nothing.
    p_object = np.where(np.abs(p_object - 0.5) < _AMBIGUOUS, 0.5, p_object)
    # Log-likelihood of the split between samples j and j + 1: background up to j, object after.
    background = np.cumsum(np.log1p(-p_object), axis=1)
    object_after = np.cumsum(np.log(p_object)[:, ::-1], axis=1)[:, ::-1]
    nearer = -1e-6 * np.abs(steps[:-1] + 0.5)  # between equal splits, the one nearest the outline
    split = np.argmax(background[:, :-1] + object_after[:, 1:] + nearer, axis=1)
    offsets = steps[split] + 0.5
    index = np.arange(len(steps))[None]
    within = index - split[:, None]  # 1, 2, ... inside the split; 0, -1, ... outside
    near_inside = (within > 0) & (within <= _CONTRAST_PX)
    near_outside = (within <= 0) & (within > -_CONTRAST_PX)
    contrast = (p_object * near_inside).sum(axis=1) / np.maximum(near_inside.sum(axis=1), 1) - (
        p_object * near_outside
    ).sum(axis=1) / np.maximum(near_outside.sum(axis=1), 1)
    snapped, strength = search_edges(gradient, image_points + offsets[:, None] * normals, normals, snap_px)
    # A line that leaves the image has no colours there to split by: the gradient places it.
    contrast = np.where(in_image.all(axis=1), contrast, 0.0)
    return offsets + np.where(strength > 0, snapped, 0.0), np.clip(contrast, 0.0, 1.0)


def gauss_newton_steps(
    poses: list[Pose],
    model_points: np.ndarray,
    targets: np.ndarray,
    normals: np.ndarray,
    groups: np.ndarray,
    camera: Camera,
    huber_px: float,
) -> list[Pose]:
    """One Huber-weighted Gauss–Newton step for each of ``poses`` (G) at once, on the
    point-to-line residuals n_i · (π(R X_i + t) − y_i) of its lines, over a twist (ω, v) about
    their centre c (camera frame): p ← exp(ω)(p − c) + c + v (``cornet.geometry.twist_jacobian``).

    Args:
        model_points: (N, 3) X_i; targets: (N, 2) y_i; normals: (N, 2) n_i.
        groups: (N,) the pose (0 … G − 1) each line belongs to, ascending (each pose's lines
            together); every pose has some.
    """
    R = np.stack([p.R for p in poses])[groups]  # (N, 3, 3)
    t = np.stack([p.t for p in poses])
    cam = np.einsum("nij,nj->ni", R, model_points) + t[groups]
    centre = _sum_by_group(cam, groups, len(poses)) / np.bincount(groups, minlength=len(poses))[:, None]  # (G, 3)
    residual = np.einsum("nk,nk->n", normals, project_points(cam, camera.K) - targets)
    pixel_jacobian = twist_jacobian(cam[None], (cam - centre[groups])[None], camera.K)[0]  # (6, 2, N)
    J = np.einsum("pkn,nk->np", pixel_jacobian, normals)  # (N, 6)
    weights = np.where(np.abs(residual) <= huber_px, 1.0, huber_px / np.maximum(np.abs(residual), 1e-12))
    weighted = J * weights[:, None]
    H = _sum_by_group(weighted[:, :, None] * J[:, None, :], groups, len(poses))  # (G, 6, 6)
    gradient = _sum_by_group(weighted * residual[:, None], groups, len(poses))  # (G, 6)
    # Marquardt's damping, relative to each parameter's own curvature: rotations (px/rad) and
    # depth (px/mm, small) differ by orders of magnitude, so a damping shared by all would
    # freeze the depth.
    H += 1e-3 * np.einsum("gii->gi", H)[:, :, None] * np.eye(6) + 1e-9 * np.eye(6)
    delta = -np.linalg.solve(H, gradient[..., None])[..., 0]
    rotations, translations = [], []
    for pose, c, d in zip(poses, centre, delta, strict=True):
        rotation = cv2.Rodrigues(d[:3])[0]
        rotations.append(rotation @ pose.R)
        translations.append(rotation @ (pose.t - c) + c + d[3:])
    return Pose.many(np.stack(rotations), np.stack(translations))


def _sum_by_group(values: np.ndarray, groups: np.ndarray, count: int) -> np.ndarray:
    """(count, ...) sums of ``values`` (N, ...) over each group (N,, ascending) by runs
    (``np.add.reduceat``). Not a product with a one-hot matrix: BLAS's threads, two in each of
    the evaluation's two processes, made the search 30% slower there (``cornet eval``, 1.91 s
    against 1.47 s a search); nor ``np.add.at``, unbuffered, which took a tenth of the
    refinement's time."""
    if np.any(np.diff(groups) < 0):
        raise ValueError("groups must be ascending: each pose's lines together")
    sums = np.zeros((count, *values.shape[1:]))
    present, starts = np.unique(groups, return_index=True)
    if len(present):
        sums[present] = np.add.reduceat(values, starts, axis=0)
    return sums


def refine_to_image(
    model: CadModel,
    pose: Pose,
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings = ImageRefineSettings(),
    image: np.ndarray | None = None,
) -> Pose:
    """``pose`` moved so that the model's rendered edges lie on the image's edges.

    Args:
        model: the CAD model (a simplified copy renders faster and is enough).
        pose: the starting pose, model to camera.
        gradient: (H, W, 2) ``cornet.pose.score.image_gradients`` of the image.
        camera: the image's camera.
        image: (H, W, 3) RGB uint8, the image itself: with it, outline lines whose two sides'
            colours differ are placed by colour (``settings.colour_contrast``).
    """
    return refine_poses_to_image(model, [pose], gradient, camera, settings, image)[0]


def refine_poses_to_image(
    model: CadModel,
    poses: list[Pose],
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings = ImageRefineSettings(),
    image: np.ndarray | None = None,
) -> list[Pose]:
    """:func:`refine_to_image` of each of ``poses``, in step: each round searches the lines
    of all poses at once and takes their Gauss–Newton steps together (the cost of a round
    lay more in its many small steps than in its arithmetic). Each pose ends where it ends
    refined alone, or where the one it came close to ends (``settings.merge_within``)."""
    return refine_poses_by_pass(model, poses, gradient, camera, settings, image)[-1]


def refine_poses_by_pass(
    model: CadModel,
    poses: list[Pose],
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings = ImageRefineSettings(),
    image: np.ndarray | None = None,
) -> list[list[Pose]]:
    """:func:`refine_poses_to_image`, with where each pose stood at the end of each pass of
    the rounds (``settings.passes``): (P, N) poses, the last pass's ends last."""
    poses = list(poses)
    contours: list[ContourPoints | None] = [None] * len(poses)
    rendered = list(poses)
    active = list(range(len(poses)))
    leader = list(range(len(poses)))
    ends: list[list[Pose]] = []
    for round_index, half_range in enumerate(settings.rounds):
        if settings.merge_within is not None:
            active = _merge_close(poses, active, leader, *settings.merge_within)
        stale = [k for k in active if contours[k] is None
                 or view_change(model, rendered[k], poses[k]) > np.radians(settings.rerender_deg)]  # fmt: skip
        samplers = dict(zip(stale, _rendered_outlines(model, [poses[k] for k in stale], camera, settings.crop,
                                                      settings.max_points, np.inf), strict=True))  # fmt: skip

        def advance(part: list[int], reach: float = half_range, samplers: dict = samplers) -> list[int]:
            """The round of the poses ``part``, in one thread: their outlines sampled (or
            the last ones moved), their lines searched, their steps taken; returns those
            still active."""
            for k in part:
                if k in samplers:
                    contours[k], rendered[k] = samplers[k](), poses[k]
                else:
                    contours[k] = contours[k].moved(poses[k], camera)
            part = [k for k in part if len(contours[k].model_points) >= settings.min_lines]  # too few: stop there
            moved, enough = _refine_round([poses[k] for k in part], [contours[k] for k in part], gradient, camera,
                                          settings, reach, image)  # fmt: skip
            for k, pose in zip(part, moved, strict=True):
                poses[k] = pose
            return [k for k, e in zip(part, enough, strict=True) if e]

        # Each pose's round is its own: a share of the poses a thread, the stale ones dealt out in turn.
        threads = max(1, min(get_threads(), len(active)))
        active = sorted(k for kept in thread_map(advance, [active[i::threads] for i in range(threads)]) for k in kept)
        if (round_index + 1) % len(settings.search_px) == 0 or not active:
            ends.append([poses[_root(leader, k)] for k in range(len(poses))])
        if not active:
            break
    return ends + [ends[-1]] * (settings.passes - len(ends))  # every pose stopped early: the rest stand still


def _refine_round(
    poses: list[Pose],
    lines: list[ContourPoints],
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings,
    half_range: float,
    image: np.ndarray | None,
) -> tuple[list[Pose], np.ndarray]:
    """One round of :func:`refine_poses_to_image` for ``poses`` (G) and their outline
    samples ``lines``: the image's edges sought along the lines within ``half_range``, then
    the Gauss–Newton steps. Returns the poses moved and which had enough lines (G,) bool
    (those that had not are returned as they were)."""
    if not poses:
        return [], np.zeros(0, bool)
    groups = np.repeat(np.arange(len(poses)), [len(c.model_points) for c in lines])
    points = np.concatenate([c.image_points for c in lines])
    normals = np.concatenate([c.normals for c in lines])
    inset = np.concatenate([c.inset for c in lines])
    offsets, strength = search_edges(gradient, points, normals, half_range)
    # Lines whose best edge is weak against the others' (of the same pose) carry no evidence.
    found = np.zeros(len(points), bool)
    for g in range(len(poses)):
        own = groups == g
        if strength[own].any():
            found[own] = strength[own] > 0.3 * np.percentile(strength[own], 75)
    if image is not None and settings.colour_contrast is not None:
        by_colour, contrast = search_outline_by_colour(
            image, gradient, points, normals, half_range, np.concatenate([c.thickness for c in lines]),
            groups=groups,
        )  # fmt: skip
        separated = (contrast >= settings.colour_contrast) & (inset > 0)  # outline, not creases
        offsets = np.where(separated, by_colour, offsets)
        found |= separated
    targets = points + (offsets + inset)[:, None] * normals
    enough = np.bincount(groups[found], minlength=len(poses)) >= settings.min_lines  # too few: stop there
    use = found & enough[groups]
    moved = [pose for pose, e in zip(poses, enough, strict=True) if e]
    if moved:
        model_points = np.concatenate([c.model_points for c in lines])[use]
        renumbered = (np.cumsum(enough) - 1)[groups[use]]
        for _ in range(settings.steps_per_round):
            moved = gauss_newton_steps(moved, model_points, targets[use], normals[use], renumbered, camera,
                                       settings.huber_px)  # fmt: skip
    stepped = iter(moved)
    return [next(stepped) if e else pose for pose, e in zip(poses, enough, strict=True)], enough


def _merge_close(poses: list[Pose], active: list[int], leader: list[int], degrees: float, mm: float) -> list[int]:
    """The ``active`` poses left once each within ``degrees`` and ``mm`` of an earlier active
    one follows it (``leader`` updated in place)."""
    kept: list[int] = []
    cosine = np.cos(np.radians(degrees))
    for k in active:
        near = [j for j in kept if np.linalg.norm(poses[k].t - poses[j].t) <= mm
                and (np.trace(poses[k].R.T @ poses[j].R) - 1) / 2 >= cosine]  # fmt: skip
        if near:
            leader[k] = near[0]
        else:
            kept.append(k)
    return kept


def _root(leader: list[int], k: int) -> int:
    """The pose that pose ``k`` follows, through any chain of merges."""
    while leader[k] != k:
        k = leader[k]
    return k


# χ² with 6 degrees of freedom (a pose), 95%: how much worse a pose may explain the detected
# corners than the pose they were found with before it contradicts them.
_CHI2_6DOF_95 = 12.6
# A detection's squared error counts at most this many σ² (3σ): further off, it is an outlier
# to the pose, whichever pose it is.
_TRUNCATION = 9.0
# Arms at most this many times noisier than the apexes count in the test below.
_PRECISE_ARMS = 2.0
# Fewer inliers than this fit their pose so closely that their residuals say little of the noise.
_CORNERS_FOR_ARM_NOISE = 6


@dataclass(frozen=True)
class CornerEvidence:
    """The detected corners a pose was found from.

    Attributes:
        corners: the CAD model's corners.
        detected: (D, 2) detected apexes (pixels).
        inliers: (D,) bool, the detections the pose explained.
        model_points: (M, 7, 3) and image_points: (M, 7, 2), the control points of the M
            inliers and of the CAD corners they were matched to, in the matched order.
    """

    corners: Corners
    detected: np.ndarray
    inliers: np.ndarray
    model_points: np.ndarray
    image_points: np.ndarray

    def apex_errors(self, pose: Pose, camera: Camera) -> np.ndarray:
        """(D,) pixels from each detected apex to the nearest CAD apex that faces the camera
        under ``pose`` (inf where none does)."""
        return apex_errors(self.corners, self.detected, pose, camera)

    def arm_errors(self, pose: Pose, camera: Camera) -> np.ndarray:
        """(M, 6) pixels from each inlier's six other control points to their matched CAD points."""
        projected = project(self.model_points[:, 1:].reshape(-1, 3), pose, camera).reshape(-1, 6, 2)
        return np.linalg.norm(projected - self.image_points[:, 1:], axis=2)


def apex_errors(corners: Corners, detected: np.ndarray, pose: Pose, camera: Camera) -> np.ndarray:
    """(D,) pixels from each detected apex (D, 2) to the nearest apex of ``corners`` that faces
    the camera under ``pose`` (inf where none does)."""
    facing = facing_corners(corners, pose, cosine=0.0)
    if not len(facing):
        return np.full(len(detected), np.inf)
    projected = project(corners.apex[facing], pose, camera)
    return np.linalg.norm(detected[:, None] - projected[None], axis=2).min(axis=1)


def apex_cost(corners: Corners, detected: np.ndarray, pose: Pose, camera: Camera, sigma: float) -> float:
    """How badly ``pose`` explains the detected apexes (D, 2): Σ min(e²/σ², 9) over all of
    them (MSAC), e from :func:`apex_errors`."""
    return _msac(apex_errors(corners, detected, pose, camera), sigma)


def _msac(errors: np.ndarray, sigma: float) -> float:
    """Σ min(e²/σ², 9) over ``errors`` (N,) pixels: each counts at most as an outlier."""
    return float(np.sum(np.minimum((errors / sigma) ** 2, _TRUNCATION)))


def _noise(errors: np.ndarray, least: float) -> float:
    """σ of 2D Gaussian errors from the norms (N,) of their residuals after a pose fit, at
    least ``least``: the median of the norm is 1.177 σ; the fit took six degrees of freedom
    (three points or fewer leave it nothing to tell their noise by)."""
    equations = 2 * errors.size
    if equations <= 6:
        return least
    unbiased = np.sqrt(equations / (equations - 6))
    return max(float(np.median(errors)) / 1.177 * unbiased, least)


def consistent_with_corners(
    start: Pose,
    end: Pose,
    evidence: CornerEvidence,
    camera: Camera,
    least_noise: tuple[float, float] = ImageRefineSettings.corner_noise_px,
) -> bool:
    """Whether ``end`` explains the detected corners about as well as ``start`` did: the
    growth of a cost, each error in units of its kind's noise, stays within what six
    degrees of freedom explain 95% of the time.

    Apexes: each pose is judged by its own matches (every detected apex to the nearest facing
    CAD apex), since a pose off by a tenth of the object matches some detections to the
    wrong corners, by a truncated quadratic (MSAC) Σ min(e²/σ², 9) over all detections. σ,
    the apexes' noise, is estimated from the inliers' errors at ``start``, and is at least
    ``least_noise[0]`` (``ImageRefineSettings.corner_noise_px``; the other points' at least
    ``least_noise[1]``).

    The other control points count where there are enough inliers (6) to tell their noise
    and they are nearly as precise as the apexes: then they fix depth, which apexes alone
    hardly do, and ``start`` matched its corners right; they are compared under ``start``'s
    matches, those off by more than 3σ there left out. A detector's usual arms are several
    times rougher, and biased, and would only hold the pose to their bias. Where the corners
    are precise they hold the pose (edges fix depth weakly); where they are rough the image is
    free to correct it.
    """
    before = evidence.apex_errors(start, camera)
    inliers = evidence.inliers & np.isfinite(before)
    if not inliers.any():
        return True
    sigma = _noise(before[inliers], least_noise[0])
    growth = _msac(evidence.apex_errors(end, camera), sigma) - _msac(before, sigma)
    if len(evidence.model_points) >= _CORNERS_FOR_ARM_NOISE:
        arms_before = evidence.arm_errors(start, camera)
        arm_sigma = _noise(arms_before, least_noise[1])
        if arm_sigma <= _PRECISE_ARMS * sigma:
            kept = arms_before < 3 * 1.177 * arm_sigma
            arms_after = evidence.arm_errors(end, camera)
            growth += float(np.sum(arms_after[kept] ** 2 - arms_before[kept] ** 2)) / arm_sigma**2
    return growth <= _CHI2_6DOF_95


def refine_where_better(
    model: CadModel,
    poses: list[Pose],
    scores: np.ndarray,
    image: np.ndarray,
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings = ImageRefineSettings(),
    crop: tuple[int, int] = (160, 120),
    orientation: bool = True,
    evidence: list[CornerEvidence] | None = None,
    scoring_model: CadModel | None = None,
    memo: RefinementMemo | None = None,
) -> tuple[list[Pose], np.ndarray, np.ndarray, np.ndarray, ScoreWindows]:
    """Refine each pose (:func:`refine_to_image`) and keep the result where its gradient score
    beats the pose's ``scores`` (N,), computed with the same ``crop`` and ``orientation``, and
    where it does not contradict the detected corners it was found from, ``evidence``
    (:func:`consistent_with_corners`), unless it beats the pose's score by more than
    ``settings.image_overrules_corners_by``. The results are where each pass of the rounds ended
    (``settings.passes``; the passes after the first only for the ``settings.later_passes_top``
    poses whose first pass scored best): the best-scoring one that the corners allow is kept,
    since a later pass may pull a pose onto the truth a little further than rough corners agree to.

    ``model`` is refined against the image in full detail (a simplified mesh's outline is
    off by its cell size, a bias the refinement would follow); ``scoring_model`` (default:
    ``model``) is the one ``scores`` were computed with.
    Refinements already in ``memo`` (an earlier search of the image) are taken from it.

    Returns:
        the poses (N,), their scores (N,), which were replaced (N,) bool, and the crop masks
        (N, h, w) and windows of the refined poses as scored (``cornet.pose.score.score_poses``;
        those of the replaced poses are the kept poses' own).
    """
    refinements = _refined_halving(model, poses, gradient, camera, settings, image, crop, orientation, scoring_model,
                                   memo)  # fmt: skip
    scores = np.asarray(scores, dtype=float)
    chosen, chosen_scores = list(poses), scores.copy()
    replaced = np.zeros(len(poses), bool)
    picks = []
    for k, (start, refinement) in enumerate(zip(poses, refinements, strict=True)):
        p = best_allowed(start, scores[k], refinement.ends, refinement.scores,
                         None if evidence is None else evidence[k], camera, settings.corner_noise_px,
                         overruled_by=settings.image_overrules_corners_by)  # fmt: skip
        if p is not None:
            chosen[k], chosen_scores[k], replaced[k] = refinement.ends[p], refinement.scores[p], True
        picks.append(len(refinement.ends) - 1 if p is None else p)  # the last pass's, where none is kept
    kept = list(zip(refinements, picks, strict=True))
    masks = np.stack([r.masks[p] for r, p in kept])
    windows = ScoreWindows([r.windows.cameras[p] for r, p in kept], np.array([r.windows.scale[p] for r, p in kept]),
                           np.array([r.windows.origin[p] for r, p in kept]))  # fmt: skip
    return chosen, chosen_scores, replaced, masks, windows


def _remembered(
    memo: RefinementMemo | None, poses: list[Pose], settings: ImageRefineSettings, crop: tuple[int, int],
    orientation: bool,
) -> tuple[tuple, list[Refinement | None]]:
    """The memo's key of refinements made with these settings and scored so, and the one it
    holds for each of ``poses`` (None where it holds none, or there is no memo)."""
    key = (settings, crop, orientation)
    return key, [None if memo is None else memo.find(key, pose) for pose in poses]


def _refined_halving(
    model: CadModel,
    poses: list[Pose],
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings,
    image: np.ndarray,
    crop: tuple[int, int],
    orientation: bool,
    scoring_model: CadModel | None,
    memo: RefinementMemo | None,
) -> list[Refinement]:
    """:func:`refined_ends`, the passes after the first going on only from the
    ``settings.later_passes_top`` poses whose first pass scored best (the others' refinements
    hold their first pass's end alone). Refinements through every pass in ``memo`` serve as
    they are, and those made through every pass here are remembered as such."""
    top = settings.later_passes_top
    if top is None or settings.passes == 1 or len(poses) <= top:
        return refined_ends(model, poses, gradient, camera, settings, image, crop, orientation, scoring_model, memo)
    key, known = _remembered(memo, poses, settings, crop, orientation)  # refinements through every pass
    fresh = [k for k, refinement in enumerate(known) if refinement is None]
    first = refined_ends(model, [poses[k] for k in fresh], gradient, camera, replace(settings, passes=1), image, crop,
                         orientation, scoring_model, memo)  # fmt: skip
    for k, refinement in zip(fresh, first, strict=True):
        known[k] = refinement
    best_first = np.argsort([-refinement.scores[0] for refinement in known], kind="stable")[:top]
    going_on = [k for k in best_first if len(known[k].ends) < settings.passes]
    rest_of_passes = replace(settings, passes=settings.passes - 1)
    later = refined_ends(model, [known[k].ends[0] for k in going_on], gradient, camera, rest_of_passes, image, crop,
                         orientation, scoring_model, memo)  # fmt: skip
    for k, rest in zip(going_on, later, strict=True):
        one = known[k]
        windows = ScoreWindows(one.windows.cameras + rest.windows.cameras,
                               np.concatenate([one.windows.scale, rest.windows.scale]),
                               np.concatenate([one.windows.origin, rest.windows.origin]))  # fmt: skip
        known[k] = Refinement(one.ends + rest.ends, np.concatenate([one.scores, rest.scores]),
                              np.concatenate([one.masks, rest.masks]), windows)  # fmt: skip
        if memo is not None:
            memo.add(key, poses[k], known[k])
    return known


def refined_ends(
    model: CadModel,
    poses: list[Pose],
    gradient: np.ndarray,
    camera: Camera,
    settings: ImageRefineSettings,
    image: np.ndarray,
    crop: tuple[int, int],
    orientation: bool,
    scoring_model: CadModel | None = None,
    memo: RefinementMemo | None = None,
) -> list[Refinement]:
    """Each of ``poses`` (N) refined against the image (``refine_poses_by_pass``, all at once)
    and the ends of its passes scored (``scoring_model``, ``crop``, ``orientation``); taken from
    ``memo`` where it holds a refinement of a start within reach, and remembered there."""
    key, known = _remembered(memo, poses, settings, crop, orientation)
    fresh = [k for k, refinement in enumerate(known) if refinement is None]
    if fresh:
        ends = refine_poses_by_pass(model, [poses[k] for k in fresh], gradient, camera, settings, image)  # (P, F)
        flat = [pose for pass_ends in ends for pose in pass_ends]
        flat_scores, flat_masks, flat_windows = score_poses(scoring_model or model, flat, image, camera, crop,
                                                            orientation, gradient)  # fmt: skip
        for i, k in enumerate(fresh):
            own = np.arange(len(ends)) * len(fresh) + i
            known[k] = Refinement([pass_ends[i] for pass_ends in ends], flat_scores[own], flat_masks[own],
                                  flat_windows.take(own))  # fmt: skip
            if memo is not None:
                memo.add(key, poses[k], known[k])
    return known


def best_allowed(
    start: Pose,
    score: float,
    ends: list[Pose],
    end_scores: np.ndarray,
    evidence: CornerEvidence | None,
    camera: Camera,
    least_noise: tuple[float, float],
    eligible: Callable[[Pose, float], bool] | None = None,
    overruled_by: float | None = None,
) -> int | None:
    """The index of the best-scoring of the refinements ``ends`` (M) of ``start`` whose score
    ``end_scores`` (M,) beats ``score``, which ``eligible`` (end, its score → bool) accepts, if
    given, and which does not contradict the corners ``start`` was found from (``evidence``,
    :func:`consistent_with_corners`; None: no corners to ask) unless it beats ``score`` by
    more than ``overruled_by`` (None: the corners always decide); None where there is none."""
    overrule = np.inf if overruled_by is None else overruled_by
    for j in np.argsort(-np.asarray(end_scores), kind="stable"):
        if end_scores[j] <= score:
            return None
        if eligible is not None and not eligible(ends[j], float(end_scores[j])):
            continue
        if (end_scores[j] - score > overrule or evidence is None
                or consistent_with_corners(start, ends[j], evidence, camera, least_noise)):  # fmt: skip
            return int(j)
    return None
