"""Cameras, poses, projection and rotation helpers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cornet.geometry import (
    Camera,
    GeometryError,
    Pose,
    axis_angle_to_matrix,
    look_at,
    nearest_rotation,
    project,
    project_posed,
    random_rotation,
    rotation_angle,
    twist_jacobian,
)

K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.9, 270.0], [0.0, 0.0, 1.0]])


def test_projection_matches_opencv():
    rng = np.random.default_rng(0)
    pose = Pose(random_rotation(rng), np.array([10.0, -20.0, 700.0]))
    points = rng.uniform(-50, 50, (20, 3))
    ours = project(points, pose, Camera(K, 720, 540))
    rvec, _ = cv2.Rodrigues(pose.R)
    theirs, _ = cv2.projectPoints(points, rvec, pose.t, K, None)
    assert np.allclose(ours, theirs.reshape(-1, 2), atol=1e-9)


def test_projection_of_many_poses_at_once_matches_one_by_one():
    rng = np.random.default_rng(2)
    poses = [Pose(random_rotation(rng), rng.uniform([-50, -50, 500], [50, 50, 900])) for _ in range(4)]
    points = rng.uniform(-50, 50, (4, 9, 3))
    skewed = K.copy()
    skewed[0, 1] = 3.0
    pixels, cam = project_posed(np.stack([p.R for p in poses]), np.stack([p.t for p in poses]), points, skewed)
    for k, pose in enumerate(poses):
        assert np.allclose(pixels[k], project(points[k], pose, Camera(skewed, 720, 540)), atol=1e-9)
        assert np.allclose(cam[k], pose.apply(points[k]))


def test_twist_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    skewed = K.copy()
    skewed[0, 1] = 3.0
    cam = rng.uniform([-80, -60, 500], [80, 60, 800], (1, 5, 3))
    centre = cam[0].mean(axis=0)
    J = twist_jacobian(cam, cam - centre, skewed)[0]  # (6, 2, M)

    def pixels(twist: np.ndarray) -> np.ndarray:  # p ← exp(ω)(p − c) + c + v
        turned = (cam[0] - centre) @ cv2.Rodrigues(twist[:3])[0].T + centre + twist[3:]
        return project_posed(np.eye(3)[None], np.zeros((1, 3)), turned[None], skewed)[0][0]

    step = 1e-6
    for k in range(6):
        delta = np.zeros(6)
        delta[k] = step
        numeric = (pixels(delta) - pixels(-delta)) / (2 * step)  # (M, 2)
        assert np.allclose(J[k].T, numeric, rtol=1e-5, atol=1e-4), k


def test_pose_inverse_and_compose():
    rng = np.random.default_rng(1)
    a = Pose(random_rotation(rng), rng.normal(size=3))
    b = Pose(random_rotation(rng), rng.normal(size=3))
    x = rng.normal(size=(5, 3))
    assert np.allclose(a.compose(a.inverse()).matrix(), np.eye(4))
    assert np.allclose(a.compose(b).apply(x), a.apply(b.apply(x)))


def test_nearest_rotation_recovers_a_perturbed_rotation():
    rng = np.random.default_rng(2)
    R = random_rotation(rng)
    assert rotation_angle(R, nearest_rotation(R + 0.01 * rng.normal(size=(3, 3)))) < 0.02
    assert np.isclose(np.linalg.det(nearest_rotation(-np.eye(3))), 1.0)


def test_axis_angle_rotates_about_the_axis():
    R = axis_angle_to_matrix(np.array([0, 0, 2.0]), np.pi / 2)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])


def test_look_at_puts_the_target_at_the_principal_point_and_up_upwards():
    camera = Camera(K, 720, 540)
    pose = look_at(np.array([0.0, -500.0, 300.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    assert np.allclose(project(np.zeros(3), pose, camera), [360, 270])
    above = project(np.array([0.0, 0.0, 50.0]), pose, camera)
    assert above[1] < 270 and abs(above[0] - 360) < 1e-6
    right = project(np.array([50.0, 0.0, 0.0]), pose, camera)
    assert right[0] > 360  # seen from -y with z up, +x is on the right


def test_bad_cameras_and_poses_are_refused_clearly():
    with pytest.raises(GeometryError, match="focal lengths must be positive"):
        Camera(np.diag([0.0, 1.0, 1.0]), 640, 480)
    with pytest.raises(GeometryError, match="image size must be positive"):
        Camera(K, 0, 480)
    with pytest.raises(GeometryError, match="must be a rotation"):
        Pose(np.diag([1.0, 1.0, 2.0]), np.zeros(3))
    with pytest.raises(GeometryError, match="shape"):
        Camera(K, 720, 540).check_image(np.zeros((480, 640, 3), np.uint8))


def test_many_poses_are_checked_at_once_as_one_is_alone():
    rng = np.random.default_rng(2)
    R = np.stack([random_rotation(rng) for _ in range(5)])
    t = rng.normal(size=(5, 3)) * 100
    poses = Pose.many(R, t)
    assert len(poses) == 5
    assert all(np.array_equal(p.R, r) and np.array_equal(p.t, x) for p, r, x in zip(poses, R, t, strict=True))
    assert Pose.many(np.zeros((0, 3, 3)), np.zeros((0, 3))) == []
    sheared = R.copy()
    sheared[3, 0, 1] += 0.01
    with pytest.raises(GeometryError, match="must be a rotation"):
        Pose.many(sheared, t)
    with pytest.raises(GeometryError, match="finite"):
        Pose.many(R, np.where(np.arange(15).reshape(5, 3) == 7, np.nan, t))
    with pytest.raises(GeometryError, match="5 rotations for 4 translations"):
        Pose.many(R, t[:4])
