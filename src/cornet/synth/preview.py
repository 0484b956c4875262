"""Contact sheets of synthetic images with their corner labels drawn."""

from __future__ import annotations

import cv2
import numpy as np

from cornet.draw import draw_control_points
from cornet.synth.dataset import SceneMaker, SynthImage


def draw_labels(image: SynthImage) -> np.ndarray:
    """The image with every positive corner's box and control points drawn (RGB)."""
    canvas = image.rgb.copy()
    for labels in image.labels:
        if labels is None:
            continue
        for i in np.flatnonzero(labels.positive):
            draw_control_points(canvas, labels.points[i], labels.box[i])
        for i in np.flatnonzero(labels.facing & ~labels.positive):
            cv2.circle(canvas, tuple(int(v) for v in labels.points[i, 0]), 3, (120, 120, 120), 1, cv2.LINE_AA)
    return canvas


def contact_sheet(maker: SceneMaker, count: int = 6, columns: int = 3, scale: float = 0.5) -> np.ndarray:
    """``count`` images of scene 0 with labels, tiled ``columns`` wide, resized by ``scale``."""
    tiles = []
    for im_id in range(count):
        drawn = draw_labels(maker.make(0, im_id))
        tiles.append(cv2.resize(drawn, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    blank = np.zeros_like(tiles[0])
    while len(tiles) % columns:
        tiles.append(blank)
    rows = [np.concatenate(tiles[r : r + columns], axis=1) for r in range(0, len(tiles), columns)]
    return np.concatenate(rows, axis=0)
