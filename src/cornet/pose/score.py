"""Scoring a pose: how well the gradients of the CAD model rendered at the pose match the
image's gradients.

For a pose, the model is rendered (depth and normals) in a crop of at most ``crop`` pixels
around its projection, at a scale k ≤ 1; the image is cut and resized to the same window.
With g_I the image gradient (the strongest of the three colour channels' Sobel gradients at
each pixel, smoothed by a Gaussian of σ = 1 pixel) and g_R the rendering's (the strongest
3×3 Sobel gradient over the three normal channels and the silhouette), over the pixels E
where the rendering has edges (|g_R| above a tenth of its maximum):

    magnitude:    s = Σ_E |g_I| |g_R| / sqrt(Σ_E |g_I|² · Σ_E |g_R|²)
    orientation:  s = Σ_E |g_I · g_R| / sqrt(Σ_E |g_I|² · Σ_E |g_R|²)   (the default)

Both are cross-correlations in [0, 1]; the orientation variant counts an image edge only
as far as it runs along the model's edge (|cos| of the angle between the gradients), which
ranks poses better on cluttered backgrounds (see bench/pose.py and the tests). The absolute
value makes it blind to contrast polarity, unknown for a new object's appearance.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cornet.geometry import Camera, Pose
from cornet.mesh import CadModel
from cornet.pose.depth_score import MIN_SEEN, window_agreement
from cornet.render import get_renderer
from cornet.threads import thread_map


@dataclass(frozen=True)
class ScoreWindows:
    """Where each pose was scored: crop cameras and their place in the full image."""

    cameras: list[Camera]
    scale: np.ndarray  # (N,)
    origin: np.ndarray  # (N, 2) full-image pixel of the crop's top-left corner

    def take(self, index: np.ndarray) -> ScoreWindows:
        """The windows of the poses ``index`` (M,) int."""
        return ScoreWindows([self.cameras[k] for k in index], self.scale[index], self.origin[index])

    def replaced(self, index: np.ndarray, other: ScoreWindows) -> ScoreWindows:
        """These windows with those of ``index`` (M,) int taken from ``other`` (of as many poses)."""
        cameras, scale, origin = list(self.cameras), self.scale.copy(), self.origin.copy()
        for k in index:
            cameras[k] = other.cameras[k]
        scale[index], origin[index] = other.scale[index], other.origin[index]
        return ScoreWindows(cameras, scale, origin)


def strongest_gradient(channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(gx, gy) of the channel with the largest gradient at each pixel; channels (H, W, C)."""
    gx = cv2.Sobel(channels, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(channels, cv2.CV_32F, 0, 1, ksize=3)
    if gx.ndim == 2:
        return gx, gy
    strongest = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
    return np.take_along_axis(gx, strongest, 2)[..., 0], np.take_along_axis(gy, strongest, 2)[..., 0]


def _reflect_101(index: np.ndarray, size: int) -> np.ndarray:
    """Indices beyond [0, size) mirrored about the border pixel, as OpenCV's BORDER_REFLECT_101."""
    index = np.abs(index)
    return np.clip(np.where(index >= size, 2 * (size - 1) - index, index), 0, size - 1)


def strongest_gradient_at(channels: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`strongest_gradient` of ``channels`` (H, W, C) at the pixels (ys, xs) (N,) alone:
    (gx, gy), each (N,). The 3 × 3 Sobel sums at those pixels only, the border mirrored
    as OpenCV's (reflect 101): a few hundred outline samples of a window of many thousand
    pixels."""
    height, width = channels.shape[:2]
    offsets = np.array([-1, 0, 1])
    rows = _reflect_101(np.asarray(ys)[:, None] + offsets, height)  # (N, 3)
    cols = _reflect_101(np.asarray(xs)[:, None] + offsets, width)
    patches = channels.reshape(height, width, -1)[rows[:, :, None], cols[:, None, :]].astype(np.float32)
    smooth, difference = np.array([1, 2, 1], np.float32), np.array([-1, 0, 1], np.float32)
    gx = np.einsum("nijc,i,j->nc", patches, smooth, difference)  # (N, C)
    gy = np.einsum("nijc,i,j->nc", patches, difference, smooth)
    strongest = np.argmax(gx * gx + gy * gy, axis=1)
    rows = np.arange(len(strongest))
    return gx[rows, strongest], gy[rows, strongest]


def occupied_box(mask: np.ndarray, margin: int = 2) -> tuple[slice, slice] | None:
    """The rows and columns of ``mask`` (h, w) that hold its True pixels, ``margin`` more on
    each side (within the array); None if it holds none. A 3 × 3 Sobel of an array that is
    zero outside ``mask`` is zero beyond one pixel of it, so it can be taken on this box
    alone, to the same values."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return None
    height, width = mask.shape
    return (slice(max(rows[0] - margin, 0), min(rows[-1] + margin + 1, height)),
            slice(max(cols[0] - margin, 0), min(cols[-1] + margin + 1, width)))  # fmt: skip


def score_windows(model: CadModel, poses: list[Pose], camera: Camera, crop: tuple[int, int]) -> ScoreWindows:
    """A crop camera per pose, centred on the projection of the model's bounding box."""
    width, height = crop
    cameras, scales, origins = [], [], []
    corners = model.bbox_corners()
    for pose in poses:
        points = pose.apply(corners)
        uv = points[:, :2] / np.maximum(points[:, 2:], 1e-6) * [camera.fx, camera.fy] + [camera.cx, camera.cy]
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        extent = np.maximum(hi - lo, 1.0) * 1.15
        k = float(min(1.0, width / extent[0], height / extent[1]))
        center = (lo + hi) / 2
        origin = center - np.array([width, height]) / (2 * k)
        # Not camera.scale(k).crop(...): a pose reaching behind the camera has a projection so
        # large that the whole image, scaled by k, would be less than a pixel wide.
        cameras.append(camera.crop(origin[0], origin[1], width, height, scale=k))
        scales.append(k)
        origins.append(origin)
    return ScoreWindows(cameras, np.array(scales), np.array(origins))


def image_window(image: np.ndarray, origin: np.ndarray, scale: float, crop: tuple[int, int]) -> np.ndarray:
    """The part of ``image`` a score window sees, resampled to ``crop`` (w, h)."""
    M = np.array([[scale, 0, -origin[0] * scale], [0, scale, -origin[1] * scale]], np.float32)
    flags = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.warpAffine(image, M, crop, flags=flags, borderMode=cv2.BORDER_REPLICATE)


def gradient_score(
    image_gx: np.ndarray, image_gy: np.ndarray, depth: np.ndarray, normals: np.ndarray, orientation: bool = True
) -> float:
    """The score of one rendering against one image window (all (h, w) arrays)."""
    box = occupied_box(depth > 0)
    if box is None:
        return 0.0
    # The rendering is empty (zero) beyond the object: its gradients, on the object's box alone.
    image_gx, image_gy, depth, normals = image_gx[box], image_gy[box], depth[box], normals[box]
    silhouette = (depth > 0).astype(np.float32)
    if silhouette.sum() < 4:
        return 0.0
    channels = np.concatenate([normals, 2.0 * silhouette[..., None]], axis=2).astype(np.float32)
    rx, ry = strongest_gradient(channels)  # the 3×3 Sobel kernel smooths enough here
    rendered = np.hypot(rx, ry)
    edges = rendered > 0.1 * rendered.max()
    if not edges.any():
        return 0.0
    ix, iy = image_gx[edges], image_gy[edges]
    rx, ry, rendered = rx[edges], ry[edges], rendered[edges]
    if orientation:
        numerator = np.abs(ix * rx + iy * ry).sum()
    else:
        numerator = (np.hypot(ix, iy) * rendered).sum()
    denominator = np.sqrt((ix * ix + iy * iy).sum() * (rendered * rendered).sum())
    return float(numerator / denominator) if denominator > 0 else 0.0


def image_gradients(image: np.ndarray) -> np.ndarray:
    """(H, W, 2) smoothed gradient (gx, gy) of the strongest colour channel of an RGB image."""
    gx, gy = strongest_gradient(image.astype(np.float32) / 255.0)
    return np.dstack([cv2.GaussianBlur(gx, (0, 0), 1.0), cv2.GaussianBlur(gy, (0, 0), 1.0)])


def score_poses(
    model: CadModel,
    poses: list[Pose],
    image: np.ndarray,
    camera: Camera,
    crop: tuple[int, int] = (160, 120),
    orientation: bool = True,
    gradients: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, ScoreWindows]:
    """Score poses of ``model`` in ``image`` (RGB (H, W, 3)).

    The image's gradients are computed once at full resolution (or passed in), then
    resampled into each window: the correlation is normalised, so their scale cancels.

    Returns:
        scores (N,), crop masks (N, h, w) of the renderings, and the windows.
    """
    scores, masks, windows, _ = score_poses_with_depth(model, poses, image, camera, crop, orientation, gradients)
    return scores, masks, windows


def score_poses_with_depth(
    model: CadModel,
    poses: list[Pose],
    image: np.ndarray,
    camera: Camera,
    crop: tuple[int, int] = (160, 120),
    orientation: bool = True,
    gradients: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    tolerance: float = 10.0,
    min_seen: float = MIN_SEEN,
) -> tuple[np.ndarray, np.ndarray, ScoreWindows, np.ndarray | None]:
    """:func:`score_poses`, and where ``depth`` (H, W) float32 mm is given, each pose's depth
    agreement (N,) along its ray in its window (``depth_score.depth_agreement``), from the
    same renderings; None without depth."""
    if not poses:
        empty = np.zeros((0, crop[1], crop[0]), bool)
        agreements = np.zeros(0) if depth is not None else None
        return np.zeros(0), empty, ScoreWindows([], np.zeros(0), np.zeros((0, 2))), agreements
    windows = score_windows(model, poses, camera, crop)
    tiles = get_renderer().render_depth_normal_tiles([model] * len(poses), poses, windows.cameras, precision="f2")
    field = image_gradients(image) if gradients is None else gradients

    def score(k: int) -> tuple[float, np.ndarray, float]:  # each thread converts its own tiles
        tile = tiles[k].astype(np.float32)
        rendered = tile[..., 3]
        window = image_window(field, windows.origin[k], windows.scale[k], crop)
        agreement = 0.0
        if depth is not None:
            agreement = window_agreement(rendered, depth, windows.origin[k], float(windows.scale[k]), crop,
                                         tolerance, min_seen)  # fmt: skip
        gradient = gradient_score(window[..., 0], window[..., 1], rendered, tile[..., :3], orientation)
        return gradient, rendered > 0, agreement

    scores, masks, agreements = zip(*thread_map(score, range(len(poses))), strict=True)
    return np.array(scores, float), np.stack(masks), windows, np.array(agreements) if depth is not None else None


def masks_in_image(masks: np.ndarray, windows: ScoreWindows, camera: Camera, factor: float = 0.25) -> np.ndarray:
    """Crop masks (N, h, w) placed in the full image at ``factor`` resolution: (N, H', W')."""
    width, height = round(camera.width * factor), round(camera.height * factor)
    out = np.zeros((len(masks), height, width), bool)
    for k, mask in enumerate(masks):
        k_scale = windows.scale[k]
        # crop pixel (x, y) is full-image pixel origin + (x, y) / k; then times factor
        M = np.array(
            [
                [factor / k_scale, 0, windows.origin[k][0] * factor],
                [0, factor / k_scale, windows.origin[k][1] * factor],
            ],
            np.float32,
        )
        out[k] = cv2.warpAffine(mask.astype(np.uint8), M, (width, height), flags=cv2.INTER_NEAREST) > 0
    return out
