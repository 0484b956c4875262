"""A camera model for rendered images: what a real sensor and its pipeline do to the pixels.

The rasteriser's images are noise-free, perfectly sharp, evenly lit to the edges and exactly
white-balanced; photographs are none of these. :func:`apply_sensor` applies, in the order a
camera does: lens blur (defocus or motion), vignetting, white balance error, the Bayer mosaic
and its demosaicing, shot and read noise, and JPEG compression. Each image draws its own
strengths from ``rng`` (a plain webcam to a good industrial camera).
"""

from __future__ import annotations

import cv2
import numpy as np


def lens_blur(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Defocus (a Gaussian of σ 0–1.5 px) or a short motion streak (3–7 px)."""
    if rng.random() < 0.2:
        length = int(rng.integers(3, 8))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2] = 1.0 / length
        rotation = cv2.getRotationMatrix2D((length / 2 - 0.5, length / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
        kernel = cv2.warpAffine(kernel, rotation, (length, length))
        return cv2.filter2D(image, -1, kernel / max(kernel.sum(), 1e-6))
    sigma = float(rng.uniform(0.0, 1.5))
    return cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0.3 else image


def vignetting(height: int, width: int, strength: float) -> np.ndarray:
    """(H, W) gain, 1 at the centre falling to 1 - strength at the corners (cos⁴-like)."""
    yy, xx = np.mgrid[:height, :width].astype(np.float32)
    r2 = ((xx - width / 2) ** 2 + (yy - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
    return 1.0 - strength * r2**1.5


def bayer_round_trip(image: np.ndarray) -> np.ndarray:
    """RGB -> an RGGB mosaic -> RGB by OpenCV's bilinear demosaicing: colour fringes at edges."""
    h, w = image.shape[:2]
    mosaic = np.zeros((h, w), image.dtype)
    mosaic[0::2, 0::2] = image[0::2, 0::2, 0]
    mosaic[0::2, 1::2] = image[0::2, 1::2, 1]
    mosaic[1::2, 0::2] = image[1::2, 0::2, 1]
    mosaic[1::2, 1::2] = image[1::2, 1::2, 2]
    # OpenCV names patterns from the second row's second pixel: RGGB is its "BG".
    return cv2.cvtColor(mosaic, cv2.COLOR_BayerBG2RGB)


def apply_sensor(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 -> the same as a camera would have recorded it, (H, W, 3) uint8."""
    h, w = rgb.shape[:2]
    image = lens_blur(rgb, rng).astype(np.float32) / 255.0
    image *= vignetting(h, w, float(rng.uniform(0.0, 0.45)))[..., None]
    image *= np.exp(rng.normal(0.0, 0.08, 3)).astype(np.float32)  # white balance
    image *= np.float32(np.exp(rng.normal(0.0, 0.2)))  # exposure
    image = np.clip(image, 0, 1)
    # Shot noise grows with the signal, read noise does not (σ in units of full scale).
    shot, read = float(rng.uniform(0.0, 0.02)), float(rng.uniform(0.002, 0.015))
    noise = rng.standard_normal(image.shape, dtype=np.float32)
    image = image + noise * np.sqrt(shot**2 * image + read**2)
    image = np.clip(np.round(image * 255), 0, 255).astype(np.uint8)
    if rng.random() < 0.7:
        image = bayer_round_trip(image)
    quality = int(rng.integers(55, 96))
    _, encoded = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(encoded, cv2.IMREAD_COLOR)[..., ::-1].copy()
