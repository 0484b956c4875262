"""Procedural textures for the ground plane of synthetic scenes.

Each maker is a pure function of a numpy Generator and a size, returning (H, W, 3) uint8.
Variety matters more than realism: the detector must learn that corners are geometry, not
the patterns around them.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

Texture = np.ndarray


def _random_color(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0, 255, 3)


def _mix(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Blend colours a and b (3,) by ``mask`` (H, W) in [0, 1]."""
    return mask[..., None] * a + (1.0 - mask[..., None]) * b


def _noise(rng: np.random.Generator, size: int, octaves: int = 5) -> np.ndarray:
    """Fractal value noise (size, size) in [0, 1]."""
    total = np.zeros((size, size), np.float32)
    weight = 1.0
    for octave in range(octaves):
        cells = 2 ** (octave + 2)
        layer = rng.random((cells, cells)).astype(np.float32)
        total += weight * cv2.resize(layer, (size, size), interpolation=cv2.INTER_CUBIC)
        weight *= rng.uniform(0.4, 0.7)
    total -= total.min()
    return total / max(float(total.max()), 1e-6)


def noise(rng: np.random.Generator, size: int) -> Texture:
    return _mix(_noise(rng, size), _random_color(rng), _random_color(rng))


def stripes(rng: np.random.Generator, size: int) -> Texture:
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    angle = rng.uniform(0, np.pi)
    period = rng.uniform(8, size / 4)
    phase = (x * np.cos(angle) + y * np.sin(angle)) / period
    wave = 0.5 + 0.5 * np.sin(2 * np.pi * phase)
    if rng.random() < 0.5:
        wave = (wave > rng.uniform(0.3, 0.7)).astype(np.float32)
    return _mix(wave, _random_color(rng), _random_color(rng))


def checkers(rng: np.random.Generator, size: int) -> Texture:
    cells = int(rng.integers(3, 24))
    y, x = np.mgrid[0:size, 0:size]
    board = ((x * cells // size + y * cells // size) % 2).astype(np.float32)
    return _mix(board, _random_color(rng), _random_color(rng))


def blotches(rng: np.random.Generator, size: int) -> Texture:
    image = np.tile(_random_color(rng), (size, size, 1)).astype(np.float32)
    for _ in range(int(rng.integers(5, 40))):
        center = tuple(int(c) for c in rng.integers(0, size, 2))
        axes = tuple(int(a) for a in rng.integers(4, size // 5, 2))
        color = tuple(float(c) for c in _random_color(rng))
        cv2.ellipse(image, center, axes, float(rng.uniform(0, 180)), 0, 360, color, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.5, 4)))


def wood(rng: np.random.Generator, size: int) -> Texture:
    x = np.mgrid[0:size, 0:size][1].astype(np.float32) / size
    warp = _noise(rng, size, octaves=3)
    rings = np.sin(2 * np.pi * (rng.uniform(5, 25) * (x + rng.uniform(0.1, 0.5) * warp)))
    grain = 0.5 + 0.5 * rings
    base = np.array([rng.uniform(90, 200), rng.uniform(50, 130), rng.uniform(20, 80)])
    return _mix(grain, base, base * rng.uniform(0.4, 0.8))


def lines(rng: np.random.Generator, size: int) -> Texture:
    """Random straight lines and rectangles: edges and corners that are not 3D corners."""
    image = np.tile(_random_color(rng), (size, size, 1)).astype(np.float32)
    for _ in range(int(rng.integers(10, 60))):
        color = tuple(float(c) for c in _random_color(rng))
        a = tuple(int(c) for c in rng.integers(0, size, 2))
        b = tuple(int(c) for c in rng.integers(0, size, 2))
        if rng.random() < 0.5:
            cv2.line(image, a, b, color, int(rng.integers(1, 6)), cv2.LINE_AA)
        else:
            cv2.rectangle(image, a, b, color, -1 if rng.random() < 0.5 else 2)
    return image


def plain(rng: np.random.Generator, size: int) -> Texture:
    image = np.tile(_random_color(rng), (size, size, 1)).astype(np.float32)
    return image + rng.normal(0, rng.uniform(0, 12), (size, size, 1))


MAKERS: dict[str, Callable[[np.random.Generator, int], Texture]] = {
    "noise": noise,
    "stripes": stripes,
    "checkers": checkers,
    "blotches": blotches,
    "wood": wood,
    "lines": lines,
    "plain": plain,
}


def random_texture(rng: np.random.Generator, size: int = 512) -> Texture:
    """A texture of a random kind; sometimes two kinds overlaid."""
    names = list(MAKERS)
    image = MAKERS[names[int(rng.integers(len(names)))]](rng, size)
    if rng.random() < 0.3:
        other = MAKERS[names[int(rng.integers(len(names)))]](rng, size)
        image = 0.5 * image + 0.5 * other
    return np.clip(image, 0, 255).astype(np.uint8)
