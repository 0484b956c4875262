"""The whole path for one image (cornet.pipeline)."""

from __future__ import annotations

import numpy as np

from cornet.detector.infer import Detections
from cornet.geometry import Camera
from cornet.pipeline import MAX_DETECTIONS, run_image


def test_the_search_is_given_the_best_scored_detections_in_order():
    rng = np.random.default_rng(0)
    count = MAX_DETECTIONS + 30
    scores = rng.permutation(np.linspace(0.05, 1.0, count))  # unsorted, as a caller's may be
    detections = Detections(rng.uniform(0, 300, (count, 4)), scores, rng.uniform(0, 300, (count, 7, 2)))
    camera = Camera(np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]]), 320, 240)
    image = np.zeros((240, 320, 3), np.uint8)
    chosen = run_image(image, camera, [], detections=detections).detections
    assert len(chosen) == MAX_DETECTIONS
    assert np.all(np.diff(chosen.scores) <= 0) and chosen.scores[-1] >= np.sort(scores)[-MAX_DETECTIONS]
    first = int(np.argmax(scores))  # each detection's box and points travel with its score
    assert np.array_equal(chosen.points[0], detections.points[first])
    assert np.array_equal(chosen.boxes[0], detections.boxes[first])
    assert len(run_image(image, camera, [], detections=detections, max_detections=10).detections) == 10
