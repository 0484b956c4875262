"""The offscreen renderer: depth, silhouettes, projection, occlusion, normals, batching."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cornet.geometry import Camera, GeometryError, Pose, axis_angle_to_matrix, look_at, project
from cornet.mesh import box_mesh
from cornet.render import RenderObject, TexturedPlane, egl_available, get_renderer

K = np.array([[600.0, 0.0, 161.3], [0.0, 590.0, 118.7], [0.0, 0.0, 1.0]])
CAMERA = Camera(K, 320, 240)


@pytest.fixture(scope="module")
def renderer():
    ok, reason = egl_available()
    if not ok:
        pytest.skip(f"no EGL device at all: {reason}")
    return get_renderer()


def _pixel_rays(camera: Camera) -> np.ndarray:
    """(H, W, 3) ray directions through pixel centres, z = 1."""
    u, v = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pixels @ np.linalg.inv(camera.K).T


def test_depth_of_a_tilted_plane_matches_the_ray_intersection(renderer):
    R = axis_angle_to_matrix(np.array([1.0, 0.4, 0.0]), 0.6)
    pose = Pose(R, np.array([5.0, -8.0, 600.0]))
    texture = np.full((8, 8, 3), 128, np.uint8)
    out = renderer.render([], CAMERA, plane=TexturedPlane(texture, pose, size=(3000, 3000)))
    normal, point = R[:, 2], pose.t
    rays = _pixel_rays(CAMERA)
    expected = (normal @ point) / (rays @ normal)  # z of the hit, since rays have z = 1
    assert out.depth.min() > 0
    assert np.abs(out.depth - expected).max() < 0.5


def test_depth_of_a_box_matches_its_front_face(renderer):
    box = box_mesh((100, 80, 60))
    pose = Pose(np.eye(3), np.array([0.0, 0.0, 500.0]))
    out = renderer.render([RenderObject(box, pose)], CAMERA)
    front = out.instance == 0
    assert front.sum() > 1000
    assert np.abs(out.depth[front] - 470.0).max() < 0.5
    assert np.all(out.depth[~front] == 0)


def test_box_silhouette_matches_the_hull_of_its_projected_corners(renderer):
    box = box_mesh((90, 70, 50))
    pose = look_at(np.array([250.0, -300.0, 280.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    out = renderer.render([RenderObject(box, pose)], CAMERA, silhouettes=True)
    hull = cv2.convexHull(project(box.bbox_corners(), pose, CAMERA).astype(np.float32))
    # Rasterise the polygon by pixel centres, as the renderer does.
    u, v = np.meshgrid(np.arange(CAMERA.width) + 0.5, np.arange(CAMERA.height) + 0.5)
    inside = np.array(
        [
            cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0
            for x, y in zip(u.ravel(), v.ravel(), strict=True)
        ]
    ).reshape(u.shape)
    silhouette = out.silhouettes[0]
    iou = (silhouette & inside).sum() / (silhouette | inside).sum()
    assert iou > 0.98


def test_projected_vertex_lands_on_the_pixel_that_shows_it(renderer):
    marker = box_mesh((1.0, 1.0, 1.0))
    rng = np.random.default_rng(0)
    for _ in range(5):
        point = np.array([rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(400, 700)])
        pose = Pose(np.eye(3), point)
        out = renderer.render([RenderObject(marker, pose)], CAMERA)
        u, v = project(np.zeros(3), pose, CAMERA)
        assert out.instance[int(v), int(u)] == 0
        ys, xs = np.nonzero(out.instance == 0)
        assert abs(xs.mean() + 0.5 - u) < 1.0 and abs(ys.mean() + 0.5 - v) < 1.0


def test_occluded_object_keeps_its_silhouette_but_loses_visible_pixels(renderer):
    back = box_mesh((80, 80, 40))
    front = box_mesh((30, 30, 30))
    objects = [
        RenderObject(back, Pose(np.eye(3), np.array([0.0, 0.0, 600.0]))),
        RenderObject(front, Pose(np.eye(3), np.array([10.0, 0.0, 450.0]))),
    ]
    alone = renderer.render(objects[:1], CAMERA, silhouettes=True)
    both = renderer.render(objects, CAMERA, silhouettes=True)
    assert both.visible_mask(0).sum() < 0.8 * alone.visible_mask(0).sum()
    assert np.array_equal(both.silhouettes[0], alone.silhouettes[0])
    assert np.array_equal(both.visible_mask(1), both.silhouettes[1])


def test_normals_face_the_camera(renderer, tless_models):
    model = tless_models[6]
    pose = look_at(np.array([200.0, -350.0, 250.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    out = renderer.render([RenderObject(model, pose)], CAMERA)
    visible = out.instance == 0
    facing = np.einsum("hwc,hwc->hw", out.normals, _pixel_rays(CAMERA))[visible]
    assert np.allclose(np.linalg.norm(out.normals[visible], axis=1), 1.0, atol=1e-3)
    assert np.mean(facing < 0) > 0.995  # a few silhouette pixels graze at 90°


def test_batched_depth_equals_single_renders(renderer, tless_models):
    model = tless_models[19]
    rng = np.random.default_rng(1)
    poses, cameras = [], []
    for _ in range(7):
        poses.append(Pose(axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, 3)), [0, 0, 400.0]))
        cameras.append(CAMERA.crop(rng.uniform(60, 100), rng.uniform(40, 60), 160, 120))
    depth, normals = renderer.render_depth_normals([model] * 7, poses, cameras)
    assert depth.shape == (7, 120, 160) and normals.shape == (7, 120, 160, 3)
    for k in range(7):
        single = renderer.render([RenderObject(model, poses[k])], cameras[k])
        assert np.abs(depth[k] - single.depth).max() < 0.05  # mm; float rounding only


def test_batches_of_changing_sizes_give_what_each_tile_alone_gives(renderer, tless_models):
    # The tiles' framebuffer grows with the largest batch and is reused by smaller ones: what a
    # larger batch left in it must not show through.
    model = tless_models[19]
    rng = np.random.default_rng(2)
    poses = [Pose(axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, 3)), [0, 0, 400.0]) for _ in range(9)]
    cameras = [CAMERA.crop(70, 50, 160, 120)] * 9
    alone = [renderer.render([RenderObject(model, p)], c).depth for p, c in zip(poses, cameras, strict=True)]
    renderer.render_depth_normals([model] * 9, poses[::-1], cameras)  # every tile holds another pose now
    for count in (2, 9, 1, 5):
        depth, _ = renderer.render_depth_normals([model] * count, poses[:count], cameras[:count])
        for k in range(count):
            assert np.array_equal(depth[k] > 0, alone[k] > 0), (count, k)
            assert np.abs(depth[k] - alone[k]).max() < 0.05, (count, k)  # mm; float rounding only


def test_object_behind_the_camera_renders_nothing(renderer):
    out = renderer.render([RenderObject(box_mesh((50, 50, 50)), Pose(np.eye(3), [0, 0, -300.0]))], CAMERA)
    assert not out.depth.any() and np.all(out.instance == -1)


def test_bad_cameras_and_rotations_are_refused_before_rendering():
    with pytest.raises(GeometryError):
        Camera(np.diag([-1.0, 1.0, 1.0]), 320, 240)
    with pytest.raises(GeometryError):
        Camera(K, 320, 0)
    with pytest.raises(GeometryError):
        Pose(np.ones((3, 3)), np.zeros(3))


def test_torch_can_be_imported_after_the_gl_context():
    import subprocess
    import sys

    code = "from cornet.render import get_renderer; get_renderer(); import torchvision.models.detection; print('ok')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr[-2000:]
