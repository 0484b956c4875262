"""A structured-light depth camera's faults, applied to a rendered (perfect) depth image.

T-LESS's Primesense and the Kinect v1 project a dot pattern and read depth from its
disparity. What they give differs from the rasteriser's depth in four ways, each here:

- **noise** along the ray growing with the square of the distance: σ = 1.2 mm + 1.9 mm ×
  (z − 0.4 m)² (Nguyen, Izadi, Lovell, 3DIMPVT 2012: about 1.5 mm at 0.8 m, 3.5 mm at 1.5 m),
  and more on surfaces seen at a slant;
- **quantisation**: disparity comes in eighths of a pixel, so depth in steps of z² / (8 f b)
  (b = 75 mm: 2.9 mm at 1 m);
- **holes at depth edges**, where the projector's pattern is hidden from the camera (a band
  of 1–3 px on the far side of each jump in depth), and where a surface is seen at a grazing angle (the
  pattern too stretched to read, beyond 75–82°);
- **holes on dark surfaces**, which return too little of the pattern.
"""

from __future__ import annotations

import cv2
import numpy as np

BASELINE_MM = 75.0
DISPARITY_STEPS_PER_PX = 8.0
EDGE_JUMP_MM = 15.0  # a step in depth that hides the pattern behind it


def axial_noise_mm(z_mm: np.ndarray) -> np.ndarray:
    """σ (mm) of a structured-light camera's depth at ``z_mm`` (Nguyen et al. 2012)."""
    z = z_mm / 1000.0
    return 1.2 + 1.9 * (z - 0.4) ** 2


def quantise(z_mm: np.ndarray, focal_px: float) -> np.ndarray:
    """Depth rounded to the camera's disparity steps (0 stays 0)."""
    with np.errstate(divide="ignore"):
        disparity = np.where(z_mm > 0, focal_px * BASELINE_MM / np.maximum(z_mm, 1e-6), 0.0)
    steps = np.round(disparity * DISPARITY_STEPS_PER_PX) / DISPARITY_STEPS_PER_PX
    with np.errstate(divide="ignore"):
        return np.where(steps > 0, focal_px * BASELINE_MM / np.maximum(steps, 1e-9), 0.0)


def structured_light_depth(
    depth: np.ndarray, normals: np.ndarray, rgb: np.ndarray, focal_px: float, rng: np.random.Generator
) -> np.ndarray:
    """The depth (H, W) mm a structured-light camera would give of a rendered scene: its
    perfect ``depth`` (H, W) mm (0: nothing), camera-frame unit ``normals`` (H, W, 3), the
    colour image (H, W, 3) uint8 for dark surfaces, and the focal length in pixels."""
    height, width = depth.shape
    valid = depth > 0
    yy, xx = np.mgrid[:height, :width].astype(np.float32)
    rays = np.stack([xx - width / 2, yy - height / 2, np.full_like(xx, focal_px)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    cosine = np.abs(np.sum(rays * normals, axis=-1))  # 1: facing the camera, 0: grazing
    grazing = valid & (cosine < np.cos(np.radians(rng.uniform(75.0, 82.0))))

    # Edges: the projector's pattern is hidden on the far side of a jump in depth, in a band
    # as wide as the projector's offset makes it: a pixel farther than a near neighbour.
    band = int(rng.integers(1, 4))
    nearest = cv2.erode(np.where(valid, depth, np.inf).astype(np.float32), np.ones((2 * band + 1,) * 2, np.uint8))
    edges = valid & (depth - nearest > EDGE_JUMP_MM)

    luminance = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    dark = valid & (luminance < 20.0) & (rng.random(depth.shape) < 0.7)

    sigma = axial_noise_mm(depth) / np.maximum(cosine, 0.3)  # slanted: the pattern's dots smeared
    noisy = depth + rng.standard_normal(depth.shape).astype(np.float32) * sigma.astype(np.float32)
    out = quantise(noisy, focal_px).astype(np.float32)
    out[~valid | grazing | edges | dark] = 0.0
    return out
