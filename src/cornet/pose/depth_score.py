"""How well a pose's rendered depth agrees with the measured depth inside its silhouette.

Inside the rendered silhouette, each pixel with a measurement is one of three kinds:

- **agrees**: the measured depth is within ``tolerance`` of the rendered one; it counts by
  how close (1 − |difference| / tolerance);
- **occluded**: the measurement lies in front of the rendering by more than ``tolerance``:
  something stands between the camera and the object there, which is no evidence against
  the pose (other parts in a bin, a gripper);
- **misses**: the measurement lies behind the rendering: the camera sees through where the
  pose puts the object, evidence against it.

The agreement is Σ agreeing closeness / (agrees + misses), except that the object must be seen: where
fewer than ``min_seen`` of the measured pixels are not occluded, the denominator is that
share of them, so a pose pushed behind the true surface (every pixel "occluded") agrees
with nothing rather than with everything.
"""

from __future__ import annotations

import cv2
import numpy as np

# The object's surface must be seen on at least this share of its measured pixels for full
# agreement: parts in a bin are often half hidden, rarely three quarters.
MIN_SEEN = 0.25


def depth_agreement(
    rendered: np.ndarray, measured: np.ndarray, tolerance: float, min_seen: float = MIN_SEEN, along_ray: bool = False
) -> tuple[float, int]:
    """(agreement in [0, 1], the count of measured pixels in the silhouette) of a rendered
    depth (h, w) mm (0 off the object) against the measured depth (h, w) mm (0 where the
    sensor gave none); tolerance in mm. An agreement of 0 where nothing was measured.

    ``along_ray``: the agreement of the pose moved along its ray by the median difference
    first: of its shape, whatever its error in depth, which ICP corrects."""
    if rendered.shape != measured.shape:
        raise ValueError(f"rendered {rendered.shape} and measured {measured.shape} depth differ in shape")
    inside = (rendered > 0) & (measured > 0)
    counted = int(inside.sum())
    if counted == 0:
        return 0.0, 0
    difference = measured[inside] - rendered[inside]  # > 0: the measurement is behind the rendering
    if along_ray:
        difference -= np.median(difference)
    close = np.abs(difference) <= tolerance
    misses = int(np.count_nonzero(difference > tolerance))
    seen = max(int(close.sum()) + misses, min_seen * counted)
    # An agreeing pixel counts by how close it is (1 at 0 mm, 0 at the tolerance): of two poses
    # that both lie within the tolerance, the nearer agrees better.
    closeness = float(np.sum(1.0 - np.abs(difference[close]) / tolerance))
    return closeness / seen, counted


def window_depth(depth: np.ndarray, origin: np.ndarray, scale: float, crop: tuple[int, int]) -> np.ndarray:
    """The measured ``depth`` (H, W) mm that a score window (``cornet.pose.score.ScoreWindows``:
    its ``origin`` in the image and ``scale``) sees, resampled to ``crop`` (w, h) by the nearest
    pixel: depth is not averaged across an object's outline. 0 outside the image."""
    M = np.array([[scale, 0, -origin[0] * scale], [0, scale, -origin[1] * scale]], np.float32)
    return cv2.warpAffine(depth, M, crop, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def window_agreement(
    rendered: np.ndarray,
    depth: np.ndarray,
    origin: np.ndarray,
    scale: float,
    crop: tuple[int, int],
    tolerance: float,
    min_seen: float = MIN_SEEN,
) -> float:
    """The agreement along its ray of a pose rendered (h, w) mm in a score window (``origin``,
    ``scale``, ``crop``: ``cornet.pose.score.ScoreWindows``) with the measured ``depth`` (H, W)
    mm that the window sees (:func:`window_depth`)."""
    measured = window_depth(depth, origin, scale, crop)
    return depth_agreement(rendered, measured, tolerance, min_seen, along_ray=True)[0]
