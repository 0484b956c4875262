"""Restarts of the refinement against the image from nearer along the ray (``cornet.pose.depth_restart``)."""

from __future__ import annotations

import numpy as np
import pytest
from test_image_refine import CAMERA, _error, _evidence, _scene

from cornet.corners import extract_corners
from cornet.geometry import Pose, axis_angle_to_matrix, project
from cornet.pose.depth_restart import along_ray, displacement, restart_in_depth
from cornet.pose.image_refine import ImageRefineSettings, refine_where_better
from cornet.pose.score import image_gradients, score_poses

FACTORS = (0.8, 0.87, 0.94)


def _too_far(pose: Pose, factor: float, degrees: float) -> Pose:
    """``pose`` moved along its ray by ``factor`` and turned by ``degrees``: a pose from
    corners whose arms came out short."""
    turned = axis_angle_to_matrix([0.3, 1.0, -0.2], np.radians(degrees)) @ pose.R
    return Pose(turned, pose.t * factor)


def test_a_pose_moved_along_its_ray_projects_its_origin_where_it_did():
    pose = Pose(axis_angle_to_matrix([0.2, 1.0, 0.1], 0.7), np.array([40.0, -25.0, 720.0]))
    nearer = along_ray(pose, 0.9)
    origin = np.zeros((1, 3))
    np.testing.assert_allclose(project(origin, nearer, CAMERA), project(origin, pose, CAMERA), atol=1e-9)
    assert nearer.t[2] == 0.9 * pose.t[2]
    np.testing.assert_array_equal(nearer.R, pose.R)


def test_the_displacement_of_a_pose_is_the_mean_shift_of_its_box_corners(tless_models):
    model = tless_models[26]
    pose = Pose(axis_angle_to_matrix([0.2, 1.0, 0.1], 0.7), np.array([40.0, -25.0, 720.0]))
    shifted = Pose(pose.R, pose.t + [3.0, 0.0, 4.0])
    assert displacement(model, pose, pose) == 0.0
    assert displacement(model, pose, shifted) == pytest.approx(5.0)
    turned = Pose(axis_angle_to_matrix([0.0, 0.0, 1.0], np.radians(10)) @ pose.R, pose.t)
    assert displacement(model, pose, turned) > 1.0  # a turn moves the box's corners too


def test_a_pose_too_far_comes_back_from_a_nearer_start(tless_models):
    model = tless_models[8]
    rng = np.random.default_rng(3)
    pose, image = _scene(model, rng)
    gradient = image_gradients(image)
    start = _too_far(pose, 1.12, 3.0)  # about the shipped detector's bias, 84 mm too far here
    score, _, _ = score_poses(model, [start], image, CAMERA, gradients=gradient)
    settings = ImageRefineSettings()
    restarted, restarted_score, replaced = restart_in_depth(
        model, [start], score, image, gradient, CAMERA, FACTORS, settings
    )
    assert replaced[0] and restarted_score[0] > score[0]
    assert _error(model, start, pose) > 0.1
    assert _error(model, restarted[0], pose) < 0.02


def test_a_restart_does_not_pull_the_true_pose_away(tless_models):
    for obj_id in (8, 20, 26):
        model = tless_models[obj_id]
        rng = np.random.default_rng(20 + obj_id)
        pose, image = _scene(model, rng)
        gradient = image_gradients(image)
        refined, score, *_ = refine_where_better(
            model, [pose], score_poses(model, [pose], image, CAMERA, gradients=gradient)[0], image, gradient, CAMERA
        )
        kept, _, _ = restart_in_depth(
            model, refined, score, image, gradient, CAMERA, FACTORS, ImageRefineSettings(), margin=0.03,
            same_within_mm=0.05 * model.diameter,
        )  # fmt: skip
        # The refinement alone may leave the truth by a few percent (edges fix depth weakly);
        # the restarts add nothing to that.
        assert _error(model, kept[0], pose) <= _error(model, refined[0], pose) + 0.005, obj_id


def test_a_restart_that_ends_near_the_pose_must_beat_it_by_the_margin(tless_models):
    model = tless_models[8]
    rng = np.random.default_rng(3)
    pose, image = _scene(model, rng)
    gradient = image_gradients(image)
    start = _too_far(pose, 1.12, 3.0)
    score, _, _ = score_poses(model, [start], image, CAMERA, gradients=gradient)

    def replaced(margin: float, same_within_mm: float) -> bool:
        return bool(restart_in_depth(model, [start], score, image, gradient, CAMERA, FACTORS, ImageRefineSettings(),
                                     margin=margin, same_within_mm=same_within_mm)[2][0])  # fmt: skip

    assert not replaced(1.0, np.inf)  # every restart counts as the same pose: none scores 1.0 more
    assert replaced(1.0, 0.0)  # every restart counts as another optimum: a better score is enough


def test_precise_corners_refuse_a_restart_they_contradict(tless_models):
    # Corners detected precisely at the far pose: the image's nearer optimum contradicts them.
    model = tless_models[8]
    corners = extract_corners(model)
    rng = np.random.default_rng(3)
    pose, image = _scene(model, rng)
    gradient = image_gradients(image)
    start = _too_far(pose, 1.12, 3.0)
    score, _, _ = score_poses(model, [start], image, CAMERA, gradients=gradient)
    evidence = _evidence(corners, start, np.random.default_rng(1), 0.5, 0.5, 12)
    precise = ImageRefineSettings(corner_noise_px=(0.5, 0.5))
    kept, kept_score, replaced = restart_in_depth(
        model, [start], score, image, gradient, CAMERA, FACTORS, precise, evidence=[evidence]
    )
    assert not replaced[0] and kept[0] is start and kept_score[0] == score[0]
