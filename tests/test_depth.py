"""Depth images: reading them, a pose's agreement with them, ICP to them, and the synthetic
structured-light camera (``cornet.depth``, ``cornet.pose.depth_score``, ``cornet.pose.icp``,
``cornet.pose.depth_refine``, ``cornet.synth.depth_sensor``)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from cornet.corners import extract_corners
from cornet.depth import backproject, read_depth
from cornet.geometry import Camera, Pose, axis_angle_to_matrix, random_rotation
from cornet.io import InputError
from cornet.pose.depth_refine import DepthSettings, align_to_depth, rank_with_depth
from cornet.pose.depth_score import depth_agreement
from cornet.pose.estimate import PoseHypothesis, PoseSettings, StageTimes, estimate_poses
from cornet.pose.score import score_windows
from cornet.pose.scored_alignment import align_scored
from cornet.render import RenderObject, TexturedPlane, get_renderer
from cornet.synth.depth_sensor import axial_noise_mm, quantise, structured_light_depth

K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.9, 270.0], [0.0, 0.0, 1.0]])
CAMERA = Camera(K, 720, 540)


def _scene_depth(model, pose: Pose, rng, noise_mm: float = 1.0, occluder: bool = False) -> np.ndarray:
    """The depth (mm) of ``model`` at ``pose`` on a table 150 mm behind it, with Gaussian noise;
    with ``occluder``, a box in front of a third of it."""
    table = TexturedPlane(np.full((8, 8, 3), 128, np.uint8), Pose(np.eye(3), [0.0, 0.0, pose.t[2] + 150.0]))
    objects = [RenderObject(model, pose)]
    if occluder:
        import trimesh

        from cornet.mesh import from_trimesh

        box = from_trimesh(trimesh.creation.box((0.35 * model.diameter, 2 * model.diameter, 20.0)))
        objects.append(RenderObject(box, Pose(np.eye(3), pose.t + [0.0, 0.0, -model.diameter])))
    depth = get_renderer().render(objects, CAMERA, plane=table).depth
    return np.where(depth > 0, depth + rng.normal(0.0, noise_mm, depth.shape), 0.0).astype(np.float32)


def _mean_distance(model, a: Pose, b: Pose) -> float:
    points = model.vertices
    return float(np.linalg.norm(a.apply(points) - b.apply(points), axis=1).mean())


def _off(pose: Pose, rng, degrees: float, mm: float) -> Pose:
    direction = rng.normal(size=3)
    return Pose(axis_angle_to_matrix(rng.normal(size=3), np.radians(degrees)) @ pose.R,
                pose.t + mm * direction / np.linalg.norm(direction))  # fmt: skip


def _write_png(path, array) -> str:
    assert cv2.imwrite(str(path), array)
    return str(path)


def test_a_bop_depth_png_reads_in_millimetres_by_its_scale(tmp_path):
    raw = np.full((540, 720), 6500, np.uint16)
    raw[:10] = 0
    depth = read_depth(_write_png(tmp_path / "depth.png", raw), CAMERA, depth_scale=0.1)
    assert depth.dtype == np.float32
    assert depth[100, 100] == pytest.approx(650.0) and depth[0, 0] == 0.0


def test_bad_depth_input_gets_an_error_naming_the_file_and_the_fault(tmp_path):
    colour = _write_png(tmp_path / "colour.png", np.full((540, 720, 3), 90, np.uint8))
    with pytest.raises(InputError, match=r"colour\.png: a depth image is one channel of 16-bit.*the colour image"):
        read_depth(colour, CAMERA)
    small = _write_png(tmp_path / "small.png", np.full((270, 360), 650, np.uint16))
    with pytest.raises(InputError, match=r"small\.png: the depth image is 360x270, the colour image .* 720x540"):
        read_depth(small, CAMERA)
    far = _write_png(tmp_path / "far.png", np.full((540, 720), 6500, np.uint16))
    with pytest.raises(InputError, match=r"far\.png: its median depth with depth scale 1000.0 .* is 6500 m"):
        read_depth(far, CAMERA, depth_scale=1000.0)
    with pytest.raises(InputError, match="depth scale must be a positive number"):
        read_depth(far, CAMERA, depth_scale=0.0)
    with pytest.raises(InputError, match=r"missing\.png: no such depth image"):
        read_depth(tmp_path / "missing.png", CAMERA)


def test_a_right_pose_agrees_with_the_depth_and_one_5_percent_too_far_does_not(tless_models):
    rng = np.random.default_rng(3)
    settings = DepthSettings()
    for obj_id in (7, 26):
        model = tless_models[obj_id]
        pose = Pose(random_rotation(rng), np.array([15.0, -10.0, 650.0]))
        measured = _scene_depth(model, pose, rng)
        for candidate, low, high in ((pose, 0.8, 1.0), (Pose(pose.R, pose.t * 1.05), 0.0, 0.1),
                                     (Pose(pose.R, pose.t * 0.95), 0.0, 0.1)):  # fmt: skip
            rendered, _ = get_renderer().render_depth_normals([model], [candidate], [CAMERA])
            agreement, counted = depth_agreement(rendered[0], measured, settings.tolerance)
            assert counted > 1000
            assert low <= agreement <= high, (obj_id, candidate.t, agreement)


def test_an_occluder_in_front_of_the_part_is_no_evidence_against_its_pose(tless_models):
    rng = np.random.default_rng(4)
    model = tless_models[8]
    pose = Pose(random_rotation(rng), np.array([0.0, 0.0, 700.0]))
    hidden = _scene_depth(model, pose, rng, occluder=True)
    rendered, _ = get_renderer().render_depth_normals([model], [pose], [CAMERA])
    in_front = (rendered[0] > 0) & (hidden < rendered[0] - 30)
    assert 0.15 < in_front.sum() / (rendered[0] > 0).sum() < 0.7  # the box hides part of it
    assert depth_agreement(rendered[0], hidden, 10.0)[0] > 0.8


def test_icp_brings_a_pose_5_degrees_and_5_mm_off_back_within_1_mm(tless_models):
    rng = np.random.default_rng(5)
    for obj_id in (7, 8, 20, 26, 29):
        model = tless_models[obj_id]
        truth = Pose(random_rotation(rng), np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), 650.0]))
        measured = _scene_depth(model, truth, rng, noise_mm=1.0)
        start = _off(truth, rng, 5.0, 5.0)
        aligned, after, before = align_to_depth(model, start, CAMERA, measured)
        assert _mean_distance(model, start, truth) > 4.0
        assert _mean_distance(model, aligned, truth) < 1.0, obj_id
        assert after > before


def test_icp_pulls_a_pose_far_too_far_along_its_ray_onto_the_part(tless_models):
    # The colour search errs most in depth: the detector's arms come out short.
    rng = np.random.default_rng(6)
    model = tless_models[20]
    truth = Pose(random_rotation(rng), np.array([20.0, 10.0, 600.0]))
    measured = _scene_depth(model, truth, rng)
    start = _off(Pose(truth.R, truth.t * 1.2), rng, 3.0, 3.0)
    aligned, _, _ = align_to_depth(model, start, CAMERA, measured)
    assert _mean_distance(model, aligned, truth) < 1.0


def test_an_alignment_that_agrees_worse_is_not_kept(tless_models, monkeypatch):
    import cornet.pose.depth_refine as depth_refine
    from cornet.pose.icp import IcpResult

    rng = np.random.default_rng(7)
    model = tless_models[26]
    truth = Pose(random_rotation(rng), np.array([0.0, 0.0, 650.0]))
    measured = _scene_depth(model, truth, rng, noise_mm=0.5)

    def astray(points, normals, pose, *args, **kwargs):  # an ICP led off by, say, an occluder
        return IcpResult(Pose(pose.R, pose.t + [30.0, 0.0, 0.0]), 100, 1.0)

    monkeypatch.setattr(depth_refine, "icp_point_to_plane", astray)
    kept, after, before = align_to_depth(model, truth, CAMERA, measured)
    assert kept is truth and after == before > 0.8


def test_the_depth_stage_ranks_the_pose_that_agrees_with_the_depth_first(tless_models):
    rng = np.random.default_rng(8)
    model = tless_models[7]
    truth = Pose(random_rotation(rng), np.array([0.0, 10.0, 700.0]))
    measured = _scene_depth(model, truth, rng)
    empty = np.zeros(0, int)
    too_far = PoseHypothesis(Pose(truth.R, truth.t * 1.3), 0.9, 0.9, 0.9, 6, empty, empty)
    near_truth = PoseHypothesis(_off(truth, rng, 4.0, 4.0), 0.5, 0.8, 0.5, 4, empty, empty)
    image = get_renderer().render([RenderObject(model, truth)], CAMERA).rgb
    unaligned = replace(DepthSettings(), refine_top=0)
    ranked = rank_with_depth([too_far, near_truth], model, image, CAMERA, measured, PoseSettings(), unaligned)
    assert ranked[0].pose is near_truth.pose
    assert ranked[0].depth_agreement > 0.3 > ranked[1].depth_agreement
    assert ranked[0].confidence == pytest.approx(0.5 * 0.8 * ranked[0].depth_agreement)  # score × separation × it
    # Aligned, both come onto the part, the pose near the truth scored again against the image.
    aligned = rank_with_depth([too_far, near_truth], model, image, CAMERA, measured, PoseSettings())
    assert _mean_distance(model, aligned[0].pose, truth) < 1.0 and aligned[0].score > 0.5


def test_backprojected_points_of_a_window_project_back_to_their_pixels_of_the_image():
    depth = np.full((4, 6), 500.0, np.float32)
    points = backproject(depth, CAMERA.crop(100, 200, 6, 4))
    u = points[..., 0] / points[..., 2] * CAMERA.fx + CAMERA.cx
    v = points[..., 1] / points[..., 2] * CAMERA.fy + CAMERA.cy
    np.testing.assert_allclose(u, np.broadcast_to(np.arange(100, 106) + 0.5, (4, 6)), atol=1e-3)
    np.testing.assert_allclose(v, np.broadcast_to(np.arange(200, 204)[:, None] + 0.5, (4, 6)), atol=1e-3)


def test_the_structured_light_camera_is_noisier_far_away_steps_its_depth_and_leaves_holes(tless_models):
    assert axial_noise_mm(np.array([800.0]))[0] == pytest.approx(1.5, abs=0.1)
    assert axial_noise_mm(np.array([1500.0]))[0] == pytest.approx(3.5, abs=0.1)
    steps = np.unique(quantise(np.linspace(990.0, 1010.0, 2000), 575.0))
    assert 2.0 < np.median(np.diff(steps)) < 4.0  # eighths of a pixel of disparity: ~2.9 mm at 1 m
    rng = np.random.default_rng(9)
    model = tless_models[25]
    pose = Pose(random_rotation(rng), np.array([0.0, 0.0, 800.0]))
    out = get_renderer().render(
        [RenderObject(model, pose)], CAMERA,
        plane=TexturedPlane(np.full((8, 8, 3), 128, np.uint8), Pose(np.eye(3), [0.0, 0.0, 1200.0])),
    )  # fmt: skip
    depth = structured_light_depth(out.depth, out.normals, out.rgb, CAMERA.fx, np.random.default_rng(0))
    table = (out.instance < 0) & (out.depth > 0)
    part = out.instance == 0
    assert depth.shape == out.depth.shape and depth.dtype == np.float32
    # Holes on the far side of the part's outline, few on the open table.
    outline = cv2.dilate(part.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & table
    assert (depth[outline] == 0).mean() > 0.3
    assert (depth[table & ~outline] == 0).mean() < 0.05
    kept = table & (depth > 0)
    spread = np.std(depth[kept] - out.depth[kept])
    assert 2.0 < spread < 8.0  # σ ≈ 3.3 mm at 1.2 m, and the disparity steps


def test_scored_poses_a_tenth_of_the_diameter_off_are_aligned_onto_the_part_from_their_score_tiles(tless_models):
    # The search's nearly right poses rank low until aligned (cornet.pose.scored_alignment).
    rng = np.random.default_rng(8)
    for obj_id in (7, 20, 29):
        model = tless_models[obj_id]
        truth = Pose(random_rotation(rng), np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), 620.0]))
        measured = _scene_depth(model, truth, rng, noise_mm=1.0)
        too_far = _off(Pose(truth.R, truth.t * (1 + 0.1 * model.diameter / 620.0)), rng, 4.0, 3.0)
        windows = score_windows(model, [too_far], CAMERA, (160, 120))
        (aligned,) = align_scored(model, [too_far], windows, (160, 120), measured, CAMERA)
        assert _mean_distance(model, too_far, truth) > 0.08 * model.diameter
        # Coarse: five steps on a tile; the best results are aligned again at full resolution.
        assert _mean_distance(model, aligned, truth) < 0.03 * model.diameter, obj_id


def test_the_search_with_depth_aligns_its_scored_poses_only_where_told_and_still_finds_the_truth(tless_models):
    model = tless_models[8]
    corners = extract_corners(model)
    rng = np.random.default_rng(9)
    truth = Pose(random_rotation(rng), np.array([10.0, -20.0, 640.0]))
    image = get_renderer().render([RenderObject(model, truth)], CAMERA).rgb
    measured = _scene_depth(model, truth, rng, noise_mm=1.0)
    # Corners whose arms read short put every first pose too far, as the detector's do.
    points = corners.control_points(20.0)
    facing = np.einsum("ij,nj->ni", truth.R, corners.outward) @ -truth.apply(corners.apex).T
    seen = np.flatnonzero(np.diag(facing) > 0)
    apex = truth.apply(points[seen, :1])
    shrunk = apex + 0.85 * (truth.apply(points[seen].reshape(-1, 3)).reshape(-1, 7, 3) - apex)
    detected = shrunk[..., :2] / shrunk[..., 2:] * [CAMERA.fx, CAMERA.fy] + [CAMERA.cx, CAMERA.cy]
    settings = replace(PoseSettings().fast(), max_results=3)
    found = {}
    for align in (False, True):
        times = StageTimes()
        found[align] = estimate_poses(model, corners, detected, image, CAMERA, settings, times, depth=measured,
                                      depth_settings=DepthSettings(align_scored=align))  # fmt: skip
        assert (times.counts.get("aligned", 0) > 0) == align
    for align in (False, True):
        assert _mean_distance(model, found[align][0].pose, truth) < 0.05 * model.diameter, align
