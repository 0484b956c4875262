"""Pictures for people (``cornet.draw``)."""

from __future__ import annotations

import cv2
import numpy as np

from cornet.draw import label


def test_a_label_is_dark_around_every_stroke_of_its_text_however_long_the_line():
    image = np.full((40, 600, 3), 128, np.uint8)
    label(image, "green: ground truth   blue: cornet's estimate   lines: detected corners", (8, 20))
    strokes = image.min(axis=2) >= 200
    darkest_nearby = cv2.erode(image.min(axis=2), np.ones((5, 5), np.uint8))
    assert strokes.sum() > 300  # the text was drawn
    # A thick dark copy beneath the text as its outline runs off the strokes along the line.
    assert (darkest_nearby[strokes] <= 40).all()
