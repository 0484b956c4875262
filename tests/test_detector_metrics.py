"""The detector's figures: the breakdown of control-point errors by arm and visibility."""

from __future__ import annotations

import numpy as np
import pytest

from cornet.corners import ALL_ORDERS, MIRRORED, PERMUTATIONS
from cornet.detector.metrics import PointBreakdown, arm_errors, arm_scale, format_breakdown


def _corner(apex=(100.0, 100.0), size=20.0) -> np.ndarray:
    """Seven image points (7, 2): apex, three arms out and three in."""
    directions = np.array([[0.0, -1.0], [0.87, 0.5], [-0.87, 0.5]])
    arms = size * np.concatenate([directions, -0.5 * directions])
    return np.concatenate([[apex], np.asarray(apex) + arms])


def _rotated(points: np.ndarray, degrees: float, scale: float = 1.0) -> np.ndarray:
    angle = np.radians(degrees)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return points[0] + scale * (points - points[0]) @ rotation.T


def test_arm_angles_and_length_factors_of_a_turned_and_grown_corner():
    truth = _corner()
    angles, lengths = arm_errors(_rotated(truth, -30.0, scale=2.0), truth)
    assert angles == pytest.approx(np.full(6, 30.0))
    assert lengths == pytest.approx(np.full(6, 2.0))
    _, shrunk = arm_errors(_rotated(truth, 0.0, scale=0.5), truth)
    assert shrunk == pytest.approx(np.full(6, 2.0))  # a factor, whichever way


def test_the_arms_scale_tells_short_arms_from_long_ones():
    truth = _corner()
    assert arm_scale(_rotated(truth, 40.0, scale=0.8), truth) == pytest.approx(0.8)
    assert arm_scale(_rotated(truth, 0.0, scale=1.25), truth) == pytest.approx(1.25)
    breakdown = PointBreakdown()
    short = _rotated(truth, 0.0, scale=0.8)
    breakdown.add(np.array([0.9, 0.9]), np.stack([short, truth + 50.0]), np.stack([truth, truth + 50.0]), np.ones(2))
    assert breakdown.rows()[0].scale_median == pytest.approx(0.9)  # the median of 0.8 and 1.0
    assert "| arms' scale median |" in format_breakdown("val", breakdown.rows())


def test_breakdown_takes_the_best_ordering_and_matches_by_apex_within_8_px():
    truths = np.stack([_corner((100, 100)), _corner((300, 100)), _corner((500, 100))])
    visible = np.array([1.0, 0.6, 0.9])
    relabelled = truths[0][list(PERMUTATIONS[1])]  # the same corner, another cyclic order
    turned = _rotated(truths[1], 10.0)
    far = truths[2] + [12.0, 0.0]  # apex 12 px off: not this corner's detection
    breakdown = PointBreakdown()
    breakdown.add(np.array([0.9, 0.8, 0.95, 0.3]), np.stack([relabelled, turned, far, truths[2]]), truths, visible)
    overall, partly, mostly, unoccluded, far, middle, near = breakdown.rows()
    assert overall.positives == 3 and overall.detected == pytest.approx(2 / 3)  # low score ignored
    assert overall.apex_median == pytest.approx(0.0)
    assert np.median(np.concatenate(breakdown.angles)) == pytest.approx(5.0)  # median of 0s and 10s
    assert unoccluded.positives == 1 and unoccluded.detected == 1.0 and unoccluded.angle_median == pytest.approx(0.0)
    assert partly.positives == 1 and partly.angle_median == pytest.approx(10.0)
    assert mostly.positives == 1 and mostly.detected == 0.0 and np.isnan(mostly.point_median)
    assert far.positives == 3 and middle.positives == 0 and near.positives == 0  # arms of 10–20 px
    assert far.detected == pytest.approx(2 / 3) and np.isnan(near.detected)
    table = format_breakdown("val", breakdown.rows())
    assert table.count("\n") == 8 and "| unoccluded | 1 | 100.0% |" in table


def test_a_mirrored_prediction_is_counted_as_one():
    truth = _corner()
    mirrored = truth[[0, 1, 3, 2, 4, 6, 5]]  # axes 2 and 3 swapped: no cyclic order undoes it
    breakdown = PointBreakdown()
    breakdown.add(np.array([0.9, 0.9]), np.stack([mirrored, truth + 50.0]), np.stack([truth, truth + 50.0]), np.ones(2))
    assert breakdown.mirrored == [True, False]
    assert breakdown.rows()[0].mirrored == pytest.approx(0.5)


def test_arms_read_on_the_wrong_sides_of_the_apex_are_counted_as_reversed():
    angles = np.radians([90.0, -20.0, 200.0])  # no symmetry in the image for another order to match
    plus = np.stack([np.cos(angles), np.sin(angles)], axis=1) * np.array([20.0, 15.0, 25.0])[:, None]
    truth = np.concatenate([[[100.0, 100.0]], 100.0 + plus, 100.0 - 0.6 * plus])
    turned = truth[[0, 4, 5, 3, 1, 2, 6]]  # axes 1 and 2 reversed: the corner turned 180° about a3
    mirrored = truth[[0, 1, 3, 2, 4, 6, 5]]
    noisy = truth + np.random.default_rng(0).normal(0.0, 2.0, truth.shape)
    breakdown = PointBreakdown()
    breakdown.add(np.full(3, 0.9), np.stack([turned, mirrored + 60.0, noisy + 120.0]),
                  np.stack([truth, truth + 60.0, truth + 120.0]), np.ones(3))  # fmt: skip
    assert breakdown.reversed == [True, False, False]
    assert breakdown.rows()[0].reversed == pytest.approx(1 / 3)
    assert "| arms reversed |" in format_breakdown("val", breakdown.rows())


def test_a_detector_trained_on_any_order_is_measured_under_all_six():
    truth = _corner()
    mirrored = truth[list(MIRRORED[1])]
    cyclic, anyhow = PointBreakdown(), PointBreakdown(orders=ALL_ORDERS)
    for breakdown in (cyclic, anyhow):
        breakdown.add(np.array([0.9]), mirrored[None], truth[None], np.ones(1))
    assert cyclic.point_errors[0] > 5.0
    assert anyhow.point_errors[0] == pytest.approx(0.0)
    assert anyhow.rows()[0].angle_median == pytest.approx(0.0)


def test_one_detection_serves_one_labelled_corner():
    truths = np.stack([_corner((100, 100)), _corner((104, 100))])
    breakdown = PointBreakdown()
    breakdown.add(np.array([0.9]), truths[:1], truths, np.ones(2))
    assert breakdown.rows()[0].detected == pytest.approx(0.5)


def test_breakdown_groups_by_convex_edges_only_where_the_labels_tell_them():
    truths = np.stack([_corner((100, 100)), _corner((300, 100)), _corner((500, 100))])
    predictions = np.stack([truths[0], _rotated(truths[1], 20.0), truths[2] + 30.0])  # the third missed
    breakdown = PointBreakdown()
    breakdown.add(np.full(3, 0.9), predictions, truths, np.ones(3), np.array([3, 0, 0]))
    rows = {row.group: row for row in breakdown.rows()}
    outer, inner = rows["3 convex edges (outer)"], rows["no convex edge (inner)"]
    assert outer.positives == 1 and outer.detected == 1.0 and outer.angle_median == pytest.approx(0.0)
    assert inner.positives == 2 and inner.detected == pytest.approx(0.5) and inner.angle_median == pytest.approx(20.0)
    assert rows["2 convex edges"].positives == 0 and rows["1 convex edge"].positives == 0
    unknown = PointBreakdown()
    unknown.add(np.full(3, 0.9), predictions, truths, np.ones(3))
    assert len(unknown.rows()) == len(breakdown.rows()) - 4  # no convexity rows without the counts
    unknown.add(np.full(3, 0.9), predictions, truths, np.ones(3), np.array([3, 0, 0]))
    assert len(unknown.rows()) == len(breakdown.rows()) - 4  # nor where only some images tell them
