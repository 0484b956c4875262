"""Flat print with sharp 2D corners and no 3D ones: the detector's hard negatives.

On photographs the detector spends its detections on printed text, keyboards, sheets of paper
and labels (docs: 100 detections at score >= 0.5 on an office desk). Each function draws one
kind of print as an RGB image; :func:`random_print` picks one with its physical size (mm), to
lie on the table as a decal (``cornet.render.TexturedPlane``), never labelled.
"""

from __future__ import annotations

import cv2
import numpy as np

_FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX, cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_PLAIN,
)  # fmt: skip
_CHARACTERS = np.array(list("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-/.:#%"))


def _ink(rng: np.random.Generator, paper: np.ndarray) -> tuple[int, int, int]:
    """A colour that reads on ``paper``: dark on light, light on dark."""
    if paper.mean() > 110:
        ink = rng.integers(0, 90, 3) if rng.random() < 0.8 else rng.integers(0, 256, 3) * 0.6
    else:
        ink = rng.integers(170, 256, 3)
    return tuple(int(v) for v in ink)


def _words(rng: np.random.Generator, length: int) -> str:
    text = "".join(rng.choice(_CHARACTERS, length))
    spaces = rng.random(length) < 0.18
    return "".join(" " if s else c for c, s in zip(text, spaces, strict=True)).strip() or "A"


def text_sheet(rng: np.random.Generator, width: int = 420, height: int = 594) -> np.ndarray:
    """A page of printed lines (a form, a manual, a delivery note), some in boxes."""
    paper = np.full((height, width, 3), rng.integers(215, 256, 3), np.uint8)
    y = int(rng.integers(20, 50))
    while y < height - 20:
        font, size = int(rng.choice(_FONTS)), float(rng.uniform(0.4, 1.4))
        thickness = int(rng.integers(1, 3))
        text = _words(rng, int(rng.integers(4, 30)))
        x = int(rng.integers(10, 60))
        cv2.putText(paper, text, (x, y), font, size, _ink(rng, paper), thickness, cv2.LINE_AA)
        if rng.random() < 0.15:  # a table cell or a tick box around it
            (w, h), _ = cv2.getTextSize(text, font, size, thickness)
            cv2.rectangle(paper, (x - 5, y - h - 5), (x + w + 5, y + 6), _ink(rng, paper), 1)
        y += int(28 * size + rng.integers(6, 30))
    return paper


def marker(rng: np.random.Generator, cells: int | None = None) -> np.ndarray:
    """A square fiducial (ArUco- or AprilTag-like): a black frame around random black cells."""
    cells = cells or int(rng.integers(4, 8))
    grid = np.zeros((cells + 2, cells + 2), np.uint8)
    grid[1:-1, 1:-1] = (rng.random((cells, cells)) < 0.5) * 255
    cell = int(rng.integers(12, 24))
    image = np.kron(grid, np.ones((cell, cell), np.uint8))
    image = np.pad(image, cell, constant_values=255)
    return np.repeat(image[..., None], 3, axis=2)


def key_array(rng: np.random.Generator) -> np.ndarray:
    """A keyboard or keypad seen from above, printed flat: rounded keys with glyphs in rows."""
    rows, cols = int(rng.integers(3, 7)), int(rng.integers(3, 16))
    key, gap = int(rng.integers(30, 50)), int(rng.integers(4, 12))
    frame = rng.integers(10, 80, 3) if rng.random() < 0.7 else rng.integers(150, 230, 3)
    face = np.clip(frame + rng.integers(-20, 60, 3), 0, 255)
    image = np.full((rows * (key + gap) + gap, cols * (key + gap) + gap, 3), frame, np.uint8)
    for r in range(rows):
        for c in range(cols):
            x, y = gap + c * (key + gap), gap + r * (key + gap)
            cv2.rectangle(image, (x, y), (x + key, y + key), tuple(int(v) for v in face), -1, cv2.LINE_AA)
            glyph = str(rng.choice(_CHARACTERS))
            cv2.putText(image, glyph, (x + key // 4, y + 2 * key // 3), cv2.FONT_HERSHEY_SIMPLEX, key / 60,
                        _ink(rng, face.astype(np.uint8)), 1, cv2.LINE_AA)  # fmt: skip
    return image


def grid_sheet(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Squared paper, a cutting mat, a calibration checkerboard or a spreadsheet."""
    ground = rng.integers(180, 256, 3) if rng.random() < 0.6 else rng.integers(20, 110, 3)
    image = np.full((size, size, 3), ground, np.uint8)
    step = int(rng.integers(12, 64))
    ink = _ink(rng, image)
    if rng.random() < 0.35:  # a checkerboard
        yy, xx = np.mgrid[:size, :size] // step
        image[(yy + xx) % 2 == 0] = ink
        return image
    thickness = int(rng.integers(1, 3))
    for v in range(0, size, step):
        cv2.line(image, (v, 0), (v, size), ink, thickness)
        cv2.line(image, (0, v), (size, v), ink, thickness)
    return image


def label(rng: np.random.Generator) -> np.ndarray:
    """A sticker: a coloured band, a bar code and a few lines of text."""
    width, height = int(rng.integers(200, 360)), int(rng.integers(110, 220))
    image = np.full((height, width, 3), rng.integers(225, 256, 3), np.uint8)
    band = int(rng.integers(0, height // 3))
    image[:band] = rng.integers(0, 256, 3)
    x = 10
    while x < width * 0.6:  # a bar code
        bar = int(rng.integers(1, 5))
        if rng.random() < 0.55:
            image[height - 50 : height - 10, x : x + bar] = 0
        x += bar
    for k in range(int(rng.integers(1, 4))):
        cv2.putText(image, _words(rng, int(rng.integers(4, 14))), (10, band + 25 + 24 * k), cv2.FONT_HERSHEY_SIMPLEX,
                    0.6, _ink(rng, image), 1, cv2.LINE_AA)  # fmt: skip
    return image


def screen(rng: np.random.Generator) -> np.ndarray:
    """A phone or monitor face: a bright window of text rows and tiles on a dark bezel."""
    width, height = 480, 320
    image = np.full((height, width, 3), rng.integers(0, 40, 3), np.uint8)
    inner = np.full((height - 40, width - 40, 3), rng.integers(120, 256, 3), np.uint8)
    for y in range(20, inner.shape[0] - 10, int(rng.integers(18, 36))):
        if rng.random() < 0.3:
            x = int(rng.integers(10, 200))
            cv2.rectangle(inner, (x, y - 12), (x + int(rng.integers(30, 120)), y + 8), _ink(rng, inner), -1)
        else:
            cv2.putText(inner, _words(rng, int(rng.integers(6, 30))), (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        _ink(rng, inner), 1, cv2.LINE_AA)  # fmt: skip
    image[20:-20, 20:-20] = inner
    return image


# Each kind with its physical size range (mm, of the image's width).
KINDS = {
    "text_sheet": (text_sheet, (100.0, 297.0)),
    "marker": (marker, (30.0, 160.0)),
    "key_array": (key_array, (80.0, 450.0)),
    "grid_sheet": (grid_sheet, (100.0, 450.0)),
    "label": (label, (40.0, 120.0)),
    "screen": (screen, (120.0, 400.0)),
}


def random_print(rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, float]]:
    """One piece of print: its RGB image (H, W, 3) uint8 and its size (width, height) in mm."""
    name = str(rng.choice(list(KINDS)))
    draw, (low, high) = KINDS[name]
    image = draw(rng)
    width = float(rng.uniform(low, high))
    return image, (width, width * image.shape[0] / image.shape[1])
