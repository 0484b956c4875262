"""Depth images: reading them as BOP stores them, and the camera-frame points they hold.

A depth image is (H, W) float32 millimetres along the optical axis (z), 0 where the sensor
gave nothing. BOP stores it as a 16-bit PNG of raw units, ``depth_mm = raw × depth_scale``
(``depth_scale`` in the image's ``scene_camera.json`` entry; 1.0 for a PNG in mm, 0.1 for
T-LESS's Primesense).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cornet.geometry import Camera
from cornet.io import InputError

# A depth image whose median valid depth lies outside this range (mm) is not of a scene a
# camera in a cell can see: the depth scale is wrong (a PNG in 0.1 mm read as mm is 10×
# too far; one in µm read as mm, 1000×).
PLAUSIBLE_MEDIAN_MM = (50.0, 20_000.0)


def read_depth(path: str | Path, camera: Camera, depth_scale: float = 1.0) -> np.ndarray:
    """Read a BOP depth PNG as (H, W) float32 mm, checked against ``camera``.

    Raises InputError naming the file where the image is not single-channel 16-bit (a colour
    PNG given as depth), its size is not the camera's, or ``depth_scale`` (mm per raw unit)
    puts the scene out of any camera's reach."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such depth image")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(f"{path}: cannot decode it as an image (corrupt or unknown format)")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise InputError(
            f"{path}: a depth image is one channel of 16-bit integers (BOP's depth PNG); this one has "
            f"{channels} channel(s) of {raw.dtype}: is it the colour image?"
        )
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"{path}: the depth scale must be a positive number of mm per unit, got {depth_scale}")
    depth = raw.astype(np.float32) * np.float32(depth_scale)
    check_depth(depth, camera, str(path), depth_scale)
    return depth


def check_depth(depth: np.ndarray, camera: Camera, name: str = "depth", depth_scale: float | None = None) -> None:
    """Raise InputError unless ``depth`` is an (H, W) image of ``camera`` in mm, of a plausible
    range (see ``PLAUSIBLE_MEDIAN_MM``); ``depth_scale`` is named in the message where given."""
    depth = np.asarray(depth)
    if depth.shape != (camera.height, camera.width):
        raise InputError(
            f"{name}: the depth image is {_size(depth)}, the colour image and its camera "
            f"{camera.width}x{camera.height}: give the depth registered to the colour camera"
        )
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if valid.size < 0.01 * depth.size:
        raise InputError(f"{name}: fewer than 1% of its pixels hold a depth")
    median = float(np.median(valid))
    low, high = PLAUSIBLE_MEDIAN_MM
    if not low <= median <= high:
        scale = f" with depth scale {depth_scale} mm per unit" if depth_scale is not None else ""
        raise InputError(
            f"{name}: its median depth{scale} is {median / 1000:.4g} m, out of a camera's reach "
            f"({low / 1000:g}–{high / 1000:g} m): check the depth scale (BOP's depth_scale, e.g. 0.1 for T-LESS)"
        )


def _size(depth: np.ndarray) -> str:
    return f"{depth.shape[1]}x{depth.shape[0]}" if depth.ndim == 2 else f"of shape {tuple(depth.shape)}"


def backproject(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """Camera-frame points (h, w, 3) mm of ``camera``'s depth image (h, w) (a window's: the
    camera cropped to it, ``Camera.crop``); (0, 0, 0) where the depth is 0."""
    h, w = depth.shape
    u = np.arange(w, dtype=np.float32) + 0.5  # pixel centres (cornet.geometry)
    v = np.arange(h, dtype=np.float32) + 0.5
    z = depth.astype(np.float32)
    x = (u[None, :] - camera.cx) / camera.fx * z
    y = (v[:, None] - camera.cy) / camera.fy * z
    return np.stack([x, y, z], axis=-1)
