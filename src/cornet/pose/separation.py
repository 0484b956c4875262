"""How well a pose's silhouette separates the image's colours: the object's just inside its
outline, the background's just outside.

For a pose rendered in a score window (``cornet.pose.score``), with I the band of silhouette
pixels within ``band_px`` of the outline and O the band of pixels as far outside it, and
h_I, h_O the colour histograms of the image window over each band (``colour_bins``, one
count added to every bin), each colour c gets the probability p(c) = h_I(c) / (h_I(c) +
h_O(c)) that it belongs inside, and the separation is

    s = mean_{x ∈ I} p(c(x)) − mean_{x ∈ O} p(c(x))     clipped to [0, 1],

c(x) the colour of pixel x. The histograms are the pose's own, so no colour of the object
need be known. At the true pose the inner band holds the object's colours alone and the outer
band the background's: they separate. A wrong pose whose outline crosses the object holds
both colours in both bands: they do not. Edges alone tell the two apart less well where the
background has texture, since a wrong outline finds edges along it too (the gradient score is
normalised by the image gradients it meets). A part standing before another of its colour
separates less at that side, so the separation only ever multiplies the gradient score
(``PoseSettings.separation_exponent``).
"""

from __future__ import annotations

import cv2
import numpy as np

from cornet.pose.image_refine import COLOUR_BIN_COUNT, colour_bins
from cornet.pose.score import ScoreWindows, image_window
from cornet.threads import thread_map

# Fewer pixels than this in either band (a pose seen almost edge-on, or far outside the
# window): no histogram to speak of, the separation is 0.
MIN_BAND_PIXELS = 12


def band_masks(silhouette: np.ndarray, band_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The pixels of ``silhouette`` (h, w) bool within ``band_px`` of its outline, and those
    outside it as near: two (h, w) bool masks."""
    mask = silhouette.astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band_px + 1, 2 * band_px + 1))
    inner = silhouette & ~cv2.erode(mask, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    outer = cv2.dilate(mask, kernel).astype(bool) & ~silhouette
    return inner, outer


def colour_separation(window: np.ndarray, silhouette: np.ndarray, band_px: int = 3) -> float:
    """The separation in [0, 1] of the colours of ``window`` (h, w, 3) RGB uint8 by the
    outline of ``silhouette`` (h, w) bool (see the module's docstring)."""
    inner, outer = band_masks(silhouette, band_px)
    if inner.sum() < MIN_BAND_PIXELS or outer.sum() < MIN_BAND_PIXELS:
        return 0.0
    bins = colour_bins(window)

    def histogram(where: np.ndarray) -> np.ndarray:
        counts = np.bincount(bins[where], minlength=COLOUR_BIN_COUNT) + 1.0
        return counts / counts.sum()

    inside, outside = histogram(inner), histogram(outer)
    p_inside = inside / (inside + outside)
    return float(np.clip(p_inside[bins[inner]].mean() - p_inside[bins[outer]].mean(), 0.0, 1.0))


def separations(
    image: np.ndarray, masks: np.ndarray, windows: ScoreWindows, crop: tuple[int, int], band_px: int = 3
) -> np.ndarray:
    """:func:`colour_separation` of each rendering ``masks`` (N, h, w) bool of
    ``cornet.pose.score.score_poses``, in its window of ``image`` (H, W, 3) RGB uint8: (N,)."""

    def one(k: int) -> float:
        return colour_separation(image_window(image, windows.origin[k], windows.scale[k], crop), masks[k], band_px)

    return np.array(thread_map(one, range(len(masks))), float).reshape(len(masks))
