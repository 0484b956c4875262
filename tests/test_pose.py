"""Pose estimation from corners: the search, refinement, scoring and its bad inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import cylinder

from cornet.corners import LABEL_ORDERS, extract_corners
from cornet.errors import CornetError
from cornet.eval.metrics import add_symmetric, mask_iou
from cornet.geometry import Camera, GeometryError, Pose, axis_angle_to_matrix, project, random_rotation, rotation_angle
from cornet.parts import pocket_block
from cornet.pose import PoseSettings, estimate_poses
from cornet.pose.estimate import (
    PoseHypothesis,
    StageTimes,
    _instance_members,
    _merge_searches,
    _one_per_instance,
    _SilhouetteOverlaps,
    seed_corners,
)
from cornet.pose.image_refine import ImageRefineSettings, apex_cost
from cornet.pose.ransac import (
    Hypotheses,
    Matches,
    MatchRule,
    _best_per_pair,
    cluster_poses,
    match_detections,
    point_weights,
    refine_poses,
)
from cornet.pose.score import (
    gradient_score,
    occupied_box,
    score_poses,
    score_windows,
    strongest_gradient,
    strongest_gradient_at,
)
from cornet.pose.simulate import facing_corners, noisy_detections, object_box, outlier_detections
from cornet.render import RenderObject, TexturedPlane, get_renderer
from cornet.symmetry import find_symmetries
from cornet.synth.textures import random_texture

K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.9, 270.0], [0.0, 0.0, 1.0]])
CAMERA = Camera(K, 720, 540)
SPACING = 20.0


_SYMMETRIES: dict[int, list] = {}


def _add(model, a: Pose, b: Pose) -> float:
    """ADD of the estimate a against the truth b, up to the model's symmetries (a pose of a
    symmetric object is only defined up to them: T-LESS 7, 8, 20, 29 have half turns)."""
    if id(model) not in _SYMMETRIES:
        _SYMMETRIES[id(model)] = find_symmetries(model).discrete
    points = model.sample_points(1000, seed=0)
    return add_symmetric(a.R, a.t, b.R, b.t, points, _SYMMETRIES[id(model)])


def _scene(model, pose: Pose, rng, textured: bool = True):
    plane = None
    if textured:
        plane = TexturedPlane(
            random_texture(rng, 256),
            Pose(np.eye(3), [0.0, 0.0, pose.t[2] + 300]),
            size=(3000, 3000),
            repeat=4,
        )
    return get_renderer().render([RenderObject(model, pose)], CAMERA, plane=plane)


def _visible_detections(
    model, corners, pose: Pose, rng, noise: float, count: int, arm_noise=None, mirrored: float = 0.0
) -> np.ndarray:
    """Projected control points of corners facing the camera, noisy, in a random ordering each."""
    chosen = rng.permutation(facing_corners(corners, pose))[:count]
    arm_noise = noise if arm_noise is None else arm_noise
    return noisy_detections(corners, chosen, pose, CAMERA, SPACING, rng, noise, arm_noise, mirrored)


def _outliers(rng, count: int) -> np.ndarray:
    return outlier_detections(CAMERA, count, rng)


def _random_pose(rng) -> Pose:
    return Pose(random_rotation(rng), np.array([rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(650, 850)]))


def _best_pose_errors(model, rng, scenes: int, detections) -> list[float]:
    """ADD (× diameter; inf where nothing was found) of the best-ranked pose in ``scenes``
    textured scenes of ``model`` at random poses, from ``detections(model, corners, pose, rng)``
    (D, 7, 2) shuffled."""
    corners = extract_corners(model)
    errors = []
    for _ in range(scenes):
        pose = _random_pose(rng)
        image = _scene(model, pose, rng).rgb
        detected = rng.permutation(detections(model, corners, pose, rng))
        results = estimate_poses(model, corners, detected, image, CAMERA, PoseSettings(spacing=SPACING))
        errors.append(_add(model, results[0].pose, pose) / model.diameter if results else np.inf)
    return errors


@pytest.mark.parametrize("obj_id", [7, 8, 20, 26, 29])
def test_recovers_the_pose_from_noisy_shuffled_detections_half_of_them_outliers(tless_models, obj_id):
    model = tless_models[obj_id]
    corners = extract_corners(model)
    rng = np.random.default_rng(obj_id)
    for _ in range(2):
        pose = _random_pose(rng)
        image = _scene(model, pose, rng).rgb
        true = _visible_detections(model, corners, pose, rng, noise=0.5, count=15)
        assert len(true) >= 3
        detected = rng.permutation(np.concatenate([true, _outliers(rng, len(true))]))
        # Told how precise its corners are, the search lets them hold the pose's depth, which
        # edges fix weakly (assuming the shipped detector's noise, 3.5 px, the image moved the
        # poses of T-LESS 20 and 26 by 3.4 and 5.0 mm in depth, 3.5 and 4.7% of the diameter).
        precise = PoseSettings(spacing=SPACING, image_refine=ImageRefineSettings(corner_noise_px=(0.5, 0.5)))
        results = estimate_poses(model, corners, detected, image, CAMERA, precise)
        assert results, "no pose found"
        assert _add(model, results[0].pose, pose) < 0.02 * model.diameter
        assert results[0].inliers >= len(true) - 1


@pytest.mark.parametrize("obj_id", [7, 8])
def test_finds_the_pose_from_imprecise_detections_whose_arms_are_worse_than_their_apexes(tless_models, obj_id):
    # Apexes to 3 px, arms to 8 px (σ), as many outliers: the 7-point rule alone found 63% of
    # such scenes of the five unseen objects; the apex-led pool and the image refinement lift it.
    def detections(model, corners, pose, rng):
        true = _visible_detections(model, corners, pose, rng, noise=3.0, count=12, arm_noise=8.0)
        return np.concatenate([true, _outliers(rng, len(true))])

    errors = _best_pose_errors(tless_models[obj_id], np.random.default_rng(100 + obj_id), 2, detections)
    assert max(errors) < 0.1


@pytest.mark.parametrize("obj_id", [8, 20])
def test_precise_detections_are_found_among_ten_times_as_many_false_ones_on_the_object(tless_models, obj_id):
    # A real detector's false detections crowd the object (six in seven detections on the
    # single-object bench), where a wrong pose finds chance inliers among them and refining
    # on them drags even an exact pose away. Over 4 scenes of each of the five unseen objects
    # the search before found 14 of 20 such scenes (these two objects: 2 of 8), it now finds 20.
    def detections(model, corners, pose, rng):
        true = _visible_detections(model, corners, pose, rng, noise=0.5, count=3)
        return np.concatenate([true, outlier_detections(CAMERA, 30, rng, region=object_box(model, pose, CAMERA))])

    errors = _best_pose_errors(tless_models[obj_id], np.random.default_rng(500 + obj_id), 2, detections)
    assert max(errors) < 0.1


def test_detections_in_mirrored_orders_are_explained_by_the_six_order_search_alone_or_beside_the_cyclic_one(
    tless_models,
):
    # A detector unsure of a corner's handedness labels it in a mirrored order: the cyclic
    # relabellings cannot make a rotation of a CAD corner fit it, the mirrored ones can.
    model = tless_models[8]
    corners = extract_corners(model)
    rng = np.random.default_rng(21)
    pose = _random_pose(rng)
    image = _scene(model, pose, rng).rgb
    true = _visible_detections(model, corners, pose, rng, noise=0.5, count=12, mirrored=1.0)
    detected = rng.permutation(np.concatenate([true, _outliers(rng, len(true))]))
    found, times = {}, {}
    for name, settings in {
        "cyclic": PoseSettings(spacing=SPACING, mirrored_search=False, stop_when_clear=False),
        "any": PoseSettings(spacing=SPACING, label_orders="any", stop_when_clear=False),
        "both": PoseSettings(spacing=SPACING, stop_when_clear=False),  # all its searches
    }.items():
        times[name] = StageTimes()
        results = estimate_poses(model, corners, detected, image, CAMERA, settings, times[name])
        found[name] = results[0] if results else None
        if name == "both":  # merged by confidence (one search's ties go to the corners instead)
            confidences = [h.confidence for h in results]
            assert confidences == sorted(confidences, reverse=True)
    for name in ("any", "both"):
        assert found[name] is not None and _add(model, found[name].pose, pose) < 0.02 * model.diameter
        assert found[name].inliers >= len(true) - 1
    # Measured: the cyclic search's best pose explains 7 of the 12 and lies 20% of the diameter off.
    assert found["cyclic"] is None or _add(model, found["cyclic"].pose, pose) > 0.05 * model.diameter
    # The two searches' work is counted together.
    hypotheses = {name: stage_times.counts["hypotheses"] for name, stage_times in times.items()}
    assert hypotheses["both"] == hypotheses["cyclic"] + hypotheses["any"]
    assert times["both"].total > times["cyclic"].total


def test_the_searches_run_cheapest_first_and_each_one_only_where_asked():
    chain = PoseSettings().searches()
    assert [(s.max_refined, s.max_scored, s.image_refine_top, s.label_orders) for s in chain] == [
        (256, 32, 12, "cyclic"), (512, 256, 36, "cyclic"), (512, 256, 36, "any"),
    ]  # fmt: skip
    assert not any(s.stop_when_clear or s.mirrored_search for s in chain)  # each one search alone
    assert len(PoseSettings(stop_when_clear=False).searches()) == 2
    assert len(PoseSettings(label_orders="any").searches()) == 2
    assert len(PoseSettings().fast().searches()) == 1
    with pytest.raises(CornetError, match=r"time_budget.*-1"):
        PoseSettings(time_budget=-1.0)


def test_the_search_stops_after_its_cheap_first_search_where_that_ones_pose_is_clear(tless_models):
    model, corners, pose, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    runs = {}
    for name, settings in {
        "clear": PoseSettings(),
        "never clear": PoseSettings(clear_confidence=1.01),  # a confidence is at most 1
        "too few inliers": PoseSettings(clear_min_inliers=9),  # 8 corners are detected
        "every search": PoseSettings(stop_when_clear=False),
    }.items():
        times = StageTimes()
        results = estimate_poses(model, corners, detected, image, CAMERA, settings, times)
        assert _add(model, results[0].pose, pose) < 0.02 * model.diameter, name
        runs[name] = (results[0], times)
    best, times = runs["clear"]
    assert best.confidence >= PoseSettings().clear_confidence
    assert (times.searches, times.stop) == (1, "clear")
    assert best.inliers >= PoseSettings().clear_min_inliers
    for unclear in ("never clear", "too few inliers"):
        assert (runs[unclear][1].searches, runs[unclear][1].stop) == (3, None), unclear
    assert (runs["every search"][1].searches, runs["every search"][1].stop) == (2, None)
    assert times.total < runs["every search"][1].total


def test_a_spent_time_budget_returns_the_best_pose_so_far_and_says_so(tless_models):
    model, corners, pose, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    times = StageTimes()
    # Spent before the first search has scored its poses: they are returned unrefined.
    results = estimate_poses(model, corners, detected, image, CAMERA, PoseSettings(time_budget=1e-6), times)
    assert (times.searches, times.stop) == (1, "time budget")
    assert times.image_refinement < 0.05 and times.depth_restart < 0.05
    assert results and _add(model, results[0].pose, pose) < 0.05 * model.diameter


def test_a_later_search_takes_the_refinements_an_earlier_one_made_from_the_same_starts(tless_models):
    from cornet.pose.image_refine import refined_ends
    from cornet.pose.refinement_memo import RefinementMemo
    from cornet.pose.score import image_gradients

    model, corners, pose, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    settings, gradient = ImageRefineSettings(), image_gradients(image)
    starts = [Pose(axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), np.radians(a)) @ pose.R, pose.t + [3.0, 0, 0])
              for a in (4.0, 8.0)]  # fmt: skip
    memo = RefinementMemo(settings.merge_within)
    first = refined_ends(model, starts, gradient, CAMERA, settings, image, (160, 120), True, memo=memo)
    beside = Pose(starts[0].R, starts[0].t + [0.5, 0.0, 0.0])  # within the refinement's merge_within
    far = Pose(starts[0].R, starts[0].t + [20.0, 0.0, 0.0])
    again = refined_ends(model, [beside, far], gradient, CAMERA, settings, image, (160, 120), True, memo=memo)
    assert memo.hits == 1 and again[0] is first[0] and again[1] is not first[0]
    other = refined_ends(model, [beside], gradient, CAMERA, replace(settings, passes=1), image, (160, 120), True,
                         memo=memo)  # fmt: skip
    assert memo.hits == 1 and len(other[0].ends) == 1  # other settings: refined anew
    for reuse in (False, True):  # the whole search's answer holds with and without the memo
        times = StageTimes()
        settings = PoseSettings(stop_when_clear=False, reuse_refinements=reuse)
        results = estimate_poses(model, corners, detected, image, CAMERA, settings, times)
        assert _add(model, results[0].pose, pose) < 0.02 * model.diameter
        assert (times.counts.get("refinements reused", 0) > 0) is reuse


def test_searches_that_differ_in_their_budgets_alone_share_their_clusters_and_end_where_each_would_alone(
    tless_models,
):
    from cornet.pose.depth_refine import DepthSettings
    from cornet.pose.estimate import _search
    from cornet.pose.refinement_memo import ClusterMemo

    model, corners, pose, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    cheap, full = PoseSettings().searches()[:2]

    def search(settings: PoseSettings, clusters: ClusterMemo | None) -> tuple[list[PoseHypothesis], StageTimes]:
        times = StageTimes()
        found = _search(model, corners, detected, image, CAMERA, settings, times, None, None, None, DepthSettings(),
                        clusters=clusters)  # fmt: skip
        return found, times

    for first, second in ((cheap, full), (full, cheap)):  # the larger budget after the smaller, and before it
        alone_clusters = ClusterMemo()
        alone, _ = search(second, alone_clusters)
        clusters = ClusterMemo()
        _, first_times = search(first, clusters)
        after, times = search(second, clusters)
        assert clusters.hits == 1 and times.pnp == 0 and times.inliers == 0  # hypotheses and pools taken
        # Each pool's clusters begin with the other search's (the clustering is greedy): those are
        # refined once. The counts hold each refined cluster and its start.
        assert times.counts["clusters reused"] == min(first_times.counts["clusters"], times.counts["clusters"]) // 2
        key = replace(second, max_refined=0, max_scored=0, image_refine_top=0)
        for pool in (0, 1):  # the clusters refined as the search alone refines them (a batch's last digits apart)
            shared, own = clusters.refined(key, pool), alone_clusters.refined(key, pool)
            assert np.array_equal(shared.starts[: len(own.starts)], own.starts)
            assert np.allclose(shared.R[: len(own.starts)], own.R, atol=1e-8)
            assert np.allclose(shared.t[: len(own.starts)], own.t, atol=1e-5)
        assert _add(model, after[0].pose, alone[0].pose) < 1e-3
        assert _add(model, after[0].pose, pose) < 0.02 * model.diameter
        assert after[0].confidence == pytest.approx(alone[0].confidence, abs=1e-6)
    _, times = search(replace(full, label_orders="any"), clusters)  # other hypotheses: nothing shared
    assert clusters.hits == 1 and "clusters reused" not in times.counts and times.pnp > 0


def test_merged_searches_keep_each_instance_once_the_most_confident_pose_of_it():
    model = pocket_block().model
    left = Pose(np.eye(3), np.array([-80.0, 0.0, 700.0]))
    right = Pose(np.eye(3), np.array([80.0, 0.0, 700.0]))
    beside_left = Pose(axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.radians(4.0)), left.t + [2.0, 0.0, 0.0])

    def result(pose: Pose, confidence: float) -> PoseHypothesis:
        return PoseHypothesis(pose, confidence, 1.0, confidence, 3, np.arange(3), np.arange(3))

    image = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
    first = [result(left, 0.6), result(right, 0.3)]
    second = [result(beside_left, 0.7)]
    merged = _merge_searches(model, first + second, image, CAMERA, PoseSettings(spacing=SPACING), None)
    assert [h.confidence for h in merged] == [0.7, 0.3]  # the left instance once, by its best pose
    assert _merge_searches(model, [], image, CAMERA, PoseSettings(spacing=SPACING), None) == []


def test_the_first_poses_come_from_corners_with_enough_convex_edges_or_from_all_where_none_has():
    corners = extract_corners(pocket_block().model)
    convex_edges = corners.edge_convex.sum(axis=1)
    assert sorted(convex_edges) == [0] * 4 + [2] * 4 + [3] * 8  # the pocket's floor, its rim, the block
    assert np.array_equal(seed_corners(corners, 2), np.flatnonzero(convex_edges >= 2))
    assert np.array_equal(seed_corners(corners, 0), np.arange(16))
    floor = corners.subset(np.flatnonzero(convex_edges == 0))
    assert np.array_equal(seed_corners(floor, 2), np.arange(4))
    with pytest.raises(CornetError, match="seed_min_convex_edges"):
        PoseSettings(seed_min_convex_edges=4)


def test_poses_seeded_by_outer_corners_alone_still_count_the_inner_ones_as_inliers():
    part = pocket_block()
    model, corners = part.model, extract_corners(part.model)
    seeding = corners.edge_convex.sum(axis=1) >= 2
    # Looking into the pocket from above: its floor's corners face the camera with the block's.
    pose = Pose(axis_angle_to_matrix([1.0, 0.2, 0.0], np.radians(150)), np.array([-40.0, 20.0, 500.0]))
    facing = facing_corners(corners, pose)
    assert (~seeding[facing]).sum() >= 2 and seeding[facing].sum() >= 2
    rng = np.random.default_rng(3)
    detected = noisy_detections(corners, facing, pose, CAMERA, SPACING, rng, 0.5, 0.5)
    image = _scene(model, pose, rng).rgb
    times = StageTimes()
    # One search's count.
    settings = PoseSettings(spacing=SPACING, seed_min_convex_edges=2, mirrored_search=False, stop_when_clear=False)
    results = estimate_poses(model, corners, detected, image, CAMERA, settings, times)
    assert times.counts["hypotheses"] <= seeding.sum() * len(detected) * 3
    assert _add(model, results[0].pose, pose) < 0.02 * model.diameter
    assert (~seeding[results[0].corners]).sum() >= 2


def test_a_single_visible_corner_still_gives_a_pose_near_the_truth(tless_models):
    model = tless_models[26]
    corners = extract_corners(model)
    rng = np.random.default_rng(5)
    pose = Pose(axis_angle_to_matrix(np.array([1.0, -0.6, 0.3]), 2.2), np.array([10.0, -5.0, 700.0]))
    image = _scene(model, pose, rng).rgb
    detected = _visible_detections(model, corners, pose, rng, noise=0.3, count=1)
    results = estimate_poses(model, corners, detected, image, CAMERA, PoseSettings(spacing=SPACING))
    assert results and results[0].inliers == 1
    assert _add(model, results[0].pose, pose) < 0.1 * model.diameter


def test_a_rough_corner_beside_a_false_one_is_found_once_enough_poses_are_refined_against_the_image(tless_models):
    # A corner with arms 8 px off gives a pose some 20° off, which ranks below poses of wrong
    # corners until the image has refined it: refining the three best, as where more corners
    # agree, ends 34% of the diameter off in this scene.
    def detections(model, corners, pose, rng):
        true = _visible_detections(model, corners, pose, rng, noise=3.0, count=1, arm_noise=8.0)
        return np.concatenate([true, _outliers(rng, 1)])

    errors = _best_pose_errors(tless_models[20], np.random.default_rng(7), 1, detections)
    assert errors[0] < 0.1


@pytest.mark.parametrize("shape", [(18, 24, 4), (5, 3, 2), (9, 7)])
def test_the_gradient_at_chosen_pixels_is_the_whole_images_sobel_there_borders_included(shape):
    channels = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    ys, xs = (index.ravel() for index in np.indices(shape[:2]))
    gx, gy = strongest_gradient(channels)
    at_x, at_y = strongest_gradient_at(channels, ys, xs)
    assert np.allclose(at_x, gx[ys, xs], atol=1e-5) and np.allclose(at_y, gy[ys, xs], atol=1e-5)


def test_score_ranks_the_true_pose_above_perturbed_ones(tless_models):
    model = tless_models[8]
    rng = np.random.default_rng(2)
    pose = _random_pose(rng)
    image = _scene(model, pose, rng).rgb
    perturbed = []
    for _ in range(12):
        R = axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(4, 12))) @ pose.R
        perturbed.append(Pose(R, pose.t + rng.normal(0, 8, 3)))
    scores, _, _ = score_poses(model, [pose, *perturbed], image, CAMERA)
    assert scores[0] > scores[1:].max()


def test_a_score_taken_on_the_renderings_box_is_the_whole_windows_correlation(tless_models):
    # gradient_score works on the rendering's box (occupied_box) alone; the module's formula
    # over the whole window, empty pixels and a random image gradient around it, is the reference.
    model = tless_models[26]
    pose = Pose(axis_angle_to_matrix([0.3, 1.0, 0.2], 1.1), np.array([10.0, -5.0, 650.0]))
    window = score_windows(model, [pose], CAMERA, (160, 120)).cameras[0]
    depth, normals = get_renderer().render_depth_normals([model], [pose], [window])
    pad = ((12, 9), (7, 15))
    depth, normals = np.pad(depth[0], pad), np.pad(normals[0], (*pad, (0, 0)))
    ix, iy = np.random.default_rng(1).normal(size=(2, *depth.shape)).astype(np.float32)
    channels = np.dstack([normals, 2.0 * (depth > 0)]).astype(np.float32)
    rx, ry = strongest_gradient(channels)
    rendered = np.hypot(rx, ry)
    edges = rendered > 0.1 * rendered.max()
    expected = np.abs(ix * rx + iy * ry)[edges].sum() / np.sqrt(
        (ix**2 + iy**2)[edges].sum() * (rendered**2)[edges].sum()
    )
    assert gradient_score(ix, iy, depth, normals) == pytest.approx(expected, rel=1e-5)


def test_a_pose_reaching_behind_the_camera_gets_a_window_of_the_crops_size(tless_models):
    # The image refinement can carry a wrong pose until the model straddles the camera's plane:
    # its projection is then millions of pixels wide, and the window must still be made.
    model = tless_models[8]
    lo = model.bounding_box[0]
    pose = Pose(np.eye(3), np.array([0.0, 0.0, -lo[2] + 1e-4]))
    windows = score_windows(model, [pose], CAMERA, (160, 120))
    assert (windows.cameras[0].width, windows.cameras[0].height) == (160, 120)
    assert 0 < windows.scale[0] < 1e-3
    near = Pose(np.eye(3), np.array([10.0, -5.0, 650.0]))
    window = score_windows(model, [near], CAMERA, (160, 120))
    scaled = CAMERA.scale(window.scale[0])
    expected = scaled.crop(*(window.origin[0] * window.scale[0]), 160, 120)
    np.testing.assert_allclose(window.cameras[0].K, expected.K)


def test_the_occupied_box_holds_the_mask_and_a_margin_within_the_array():
    mask = np.zeros((20, 30), bool)
    assert occupied_box(mask) is None
    mask[5:8, 1:4] = True
    rows, cols = occupied_box(mask, margin=2)
    assert (rows.start, rows.stop, cols.start, cols.stop) == (3, 10, 0, 6)
    assert mask[rows, cols].sum() == mask.sum()


def test_clustering_keeps_the_representatives_of_a_greedy_pass_pose_by_pose():
    rng = np.random.default_rng(4)
    centres = [(random_rotation(rng), rng.normal(0, 40, 3)) for _ in range(12)]
    R, t = [], []
    for _ in range(400):  # several blocks of the clustering, most poses near some centre
        rotation, translation = centres[rng.integers(len(centres))]
        R.append(axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 8))) @ rotation)
        t.append(translation + rng.normal(0, 4, 3))
    R, t, priority = np.array(R), np.array(t), rng.uniform(size=400)
    angle, distance = np.radians(5.0), 6.0

    def pose_by_pose(limit):
        chosen = []
        for k in np.argsort(-priority, kind="stable"):
            if not any(rotation_angle(R[k], R[j]) < angle and np.linalg.norm(t[k] - t[j]) < distance for j in chosen):
                chosen.append(int(k))
            if limit is not None and len(chosen) >= limit:
                break
        return chosen

    for limit in (None, 30):
        expected = pose_by_pose(limit)
        assert len(expected) > 64 or limit is not None
        assert cluster_poses(R, t, priority, angle, distance, limit).tolist() == expected


def test_two_instances_give_two_poses(tless_models):
    model = tless_models[29]
    corners = extract_corners(model)
    rng = np.random.default_rng(9)
    left = Pose(axis_angle_to_matrix([1.0, 0.4, 0.2], 2.0), np.array([-120.0, 0.0, 800.0]))
    right = Pose(axis_angle_to_matrix([-0.3, 1.0, 0.5], 1.3), np.array([130.0, 20.0, 800.0]))
    image = get_renderer().render([RenderObject(model, left), RenderObject(model, right)], CAMERA).rgb
    detected = np.concatenate(
        [_visible_detections(model, corners, p, rng, 0.5, 10) for p in (left, right)] + [_outliers(rng, 8)]
    )
    results = estimate_poses(model, corners, detected, image, CAMERA, PoseSettings(spacing=SPACING))
    found = [min(_add(model, r.pose, truth) for r in results[:2]) for truth in (left, right)]
    assert max(found) < 0.02 * model.diameter


def test_support_counts_an_exact_match_fully_and_a_match_at_the_tolerance_not_at_all():
    errors = np.array([[0.0, 0.15, 0.3, np.inf], [0.3, 0.3, 0.3, 0.3]])
    matches = Matches(errors, np.zeros((2, 4), int), np.zeros((2, 4), int))
    assert np.allclose(matches.support(0.3), [1.75, 0.0])
    assert list(matches.inliers(0.3).sum(axis=1)) == [2, 0]


def test_a_detection_weighed_less_must_fit_closer_to_count_and_supports_its_pose_less(tless_models):
    model = tless_models[26]
    corners = extract_corners(model)
    rng = np.random.default_rng(9)
    pose = _random_pose(rng)
    detected = _visible_detections(model, corners, pose, rng, 2.0, 6, 4.0)
    hypotheses = Hypotheses(pose.R[None], pose.t[None], np.zeros(1, int), np.zeros(1, int), np.zeros(1, int))
    model_points = corners.control_points(SPACING)
    rules = [MatchRule(0.3, 3.0), MatchRule(0.4, 3.0, 0.5)]
    weights = np.array([1.0, 0.5, 0.25, 1.0, 0.1, 0.8])
    plain = match_detections(hypotheses, model_points, corners.outward, detected, CAMERA, rules)
    weighed = match_detections(hypotheses, model_points, corners.outward, detected, CAMERA, rules,
                               detection_weights=weights)  # fmt: skip
    for rule, before, after in zip(rules, plain, weighed, strict=True):
        assert np.all(before.inliers(rule.tolerance))  # the true pose explains every one of them
        assert np.allclose(after.error, before.error / weights, rtol=1e-6)
        assert np.array_equal(after.corner, before.corner) and np.array_equal(after.sigma, before.sigma)
        assert after.support(rule.tolerance)[0] < before.support(rule.tolerance)[0]


def _eight_precise_corners_among_eight_outliers(tless_models):
    """T-LESS 20 at a random pose on a textured plane: (model, corners, pose, image, detections
    (16, 7, 2)), the first eight of them its corners to 0.5 px, the others outliers."""
    model = tless_models[20]
    corners = extract_corners(model)
    rng = np.random.default_rng(4)
    pose = _random_pose(rng)
    image = _scene(model, pose, rng).rgb
    detected = np.concatenate([_visible_detections(model, corners, pose, rng, 0.5, 8), _outliers(rng, 8)])
    return model, corners, pose, image, detected


def test_the_search_weighs_detections_by_their_scores_only_where_told_and_checks_them(tless_models):
    model, corners, pose, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    weighing = PoseSettings(score_exponent=1.0)
    plain = estimate_poses(model, corners, detected, image, CAMERA)
    all_sure = estimate_poses(model, corners, detected, image, CAMERA, weighing, detection_scores=np.ones(16))
    doubted = np.ones(len(detected))
    doubted[:4] = 0.001  # four of the eight true detections, which the pose explains to a fraction of a pixel
    unweighed = estimate_poses(model, corners, detected, image, CAMERA, detection_scores=doubted)  # the default: 0
    weighed = estimate_poses(model, corners, detected, image, CAMERA, weighing, detection_scores=doubted)
    for other in (all_sure, unweighed):
        assert [h.pose.matrix().tolist() for h in other] == [h.pose.matrix().tolist() for h in plain]
    assert plain[0].inliers >= 7
    assert not set(weighed[0].inlier_detections.tolist()) & {0, 1, 2, 3}
    assert _add(model, weighed[0].pose, pose) < 0.1 * model.diameter  # the other four still hold the pose
    with pytest.raises(CornetError, match=r"scores must have shape \(16,\)"):
        estimate_poses(model, corners, detected, image, CAMERA, weighing, detection_scores=np.ones(3))
    with pytest.raises(CornetError, match=r"scores must lie in \[0, 1\]"):
        estimate_poses(model, corners, detected, image, CAMERA, weighing, detection_scores=np.full(16, 2.0))
    with pytest.raises(CornetError, match="score_exponent"):
        PoseSettings(score_exponent=-1.0)


@pytest.mark.parametrize("label_orders", ["cyclic", "any"])
def test_matching_finds_for_every_pose_and_detection_the_best_corner_a_full_comparison_finds(
    tless_models, label_orders
):
    model = tless_models[26]
    corners = extract_corners(model)
    rng = np.random.default_rng(8)
    poses = [_random_pose(rng) for _ in range(3)]
    detected = np.concatenate([_visible_detections(model, corners, poses[0], rng, 2.0, 6, 6.0), _outliers(rng, 6)])
    hypotheses = Hypotheses(np.stack([p.R for p in poses]), np.stack([p.t for p in poses]), np.zeros(3, int),
                            np.zeros(3, int), np.zeros(3, int))  # fmt: skip
    model_points = corners.control_points(SPACING)
    rules = [MatchRule(0.3, 3.0), MatchRule(0.4, 3.0, 0.5)]
    found = match_detections(hypotheses, model_points, corners.outward, detected, CAMERA, rules,
                             LABEL_ORDERS[label_orders])  # fmt: skip
    size = np.maximum(np.linalg.norm(detected[:, 1:] - detected[:, :1], axis=2).mean(axis=1), 1.0)
    orders = np.stack(LABEL_ORDERS[label_orders])
    for h, pose in enumerate(poses):
        facing = facing_corners(corners, pose, cosine=0.0)
        projected = project(model_points[facing], pose, CAMERA)  # (F, 7, 2)
        for d in range(len(detected)):
            distances = np.linalg.norm(detected[d][orders][None] - projected[:, None], axis=3)  # (F, O, 7)
            apex = distances[:, 0, 0]
            seven = (distances @ point_weights(3.0)).min(axis=1)
            arms = np.maximum(apex, 0.5 * distances[:, :, 1:].mean(axis=2).min(axis=1))
            for rule, matches, error in zip(rules, found, (seven, arms), strict=True):
                error = np.where(apex < rule.reach * size[d], error / size[d], np.inf)
                assert np.isclose(matches.error[h, d], error.min(), rtol=1e-5)
                if np.isfinite(error.min()):
                    assert matches.corner[h, d] == facing[np.argmin(error)]
                    # The relabelling found is one under which that corner's arms lie nearest.
                    arm_sums = distances[np.argmin(error), :, 1:].sum(axis=1)
                    assert np.isclose(arm_sums[matches.sigma[h, d]], arm_sums.min(), rtol=1e-5)


def test_the_best_pair_of_each_pose_and_detection_is_its_least_error_and_the_first_of_equal_ones():
    h = np.array([0, 0, 0, 1, 1, 0, 2])
    d = np.array([4, 1, 4, 4, 4, 4, 0])
    error = np.array([0.3, 0.2, 0.1, 0.5, 0.5, 0.1, 0.7])
    ho, do, chosen = _best_per_pair(h, d, error, count=5)
    assert ho.tolist() == [0, 0, 1, 2] and do.tolist() == [1, 4, 4, 0]
    assert chosen.tolist() == [1, 2, 3, 6]  # (0, 4): pairs 2 and 5 tie at 0.1, the first wins
    assert all(len(a) == 0 for a in _best_per_pair(h[:0], d[:0], error[:0], count=5))


def test_batched_refinement_converges_every_pose_and_ignores_points_of_weight_zero():
    rng = np.random.default_rng(5)
    truths = [_random_pose(rng) for _ in range(6)]
    model_points = rng.uniform(-50, 50, (6, 30, 3))
    image_points = np.stack([project(m, p, CAMERA) for m, p in zip(model_points, truths, strict=True)])
    weights = np.ones((6, 30))
    image_points[:, :8] += rng.uniform(40, 80, (6, 8, 2))  # outliers, left out by their weight
    weights[:, :8] = 0.0
    starts = [Pose(axis_angle_to_matrix(rng.normal(size=3), np.radians(8)) @ p.R, p.t + rng.normal(0, 15, 3))
              for p in truths]  # fmt: skip
    R, t = refine_poses(
        np.stack([p.R for p in starts]), np.stack([p.t for p in starts]), model_points, image_points, weights, CAMERA
    )
    for k, truth in enumerate(truths):
        assert np.degrees(rotation_angle(R[k], truth.R)) < 0.01
        assert np.linalg.norm(t[k] - truth.t) < 0.01
    # A pose whose points all weigh zero has nothing to fit: it stays where it was.
    R, t = refine_poses(starts[0].R[None], starts[0].t[None], model_points[:1], image_points[:1],
                        np.zeros((1, 30)), CAMERA)  # fmt: skip
    assert np.allclose(R[0], starts[0].R) and np.allclose(t[0], starts[0].t)
    # Nor does one whose points surround the camera (no step is defined); the others still fit.
    R, t = refine_poses(np.stack([np.eye(3), starts[1].R]), np.stack([np.zeros(3), starts[1].t]), model_points[:2],
                        image_points[:2], weights[:2], CAMERA)  # fmt: skip
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(t))
    assert np.linalg.norm(t[1] - truths[1].t) < 0.01


def test_between_poses_of_one_instance_that_the_image_ranks_alike_the_corners_decide():
    masks = np.zeros((3, 40, 60), bool)
    masks[:2, 5:25, 5:25] = True  # poses 0 and 1: one instance
    masks[2, 10:30, 35:55] = True  # pose 2: another
    corner_cost = np.array([40.0, 3.0, 10.0])
    settings = PoseSettings()
    assert _one_per_instance(np.array([0.77, 0.75, 0.6]), masks, settings, corner_cost.__getitem__) == [1, 2]
    # ranked apart by more than the image's uncertainty, or without the corners: the ranking
    assert _one_per_instance(np.array([0.77, 0.70, 0.6]), masks, settings, corner_cost.__getitem__) == [0, 2]
    assert _one_per_instance(np.array([0.77, 0.75, 0.6]), masks, settings, None) == [0, 2]


def test_the_suppressions_overlaps_are_mask_iou_to_the_bit_empty_masks_included():
    rng = np.random.default_rng(0)
    masks = rng.random((6, 37, 45)) < rng.random((6, 1, 1))  # sizes not a multiple of 8
    masks[4] = False  # empty: IoU 0 with itself too
    masks[5] = masks[0]
    overlaps = _SilhouetteOverlaps(masks)
    for a in range(6):
        for b in range(6):
            assert overlaps(a, b) == mask_iou(masks[a], masks[b]), (a, b)
    assert overlaps(0, 5) == 1.0 and overlaps(4, 4) == 0.0


def test_the_restarts_of_an_instance_take_its_best_distinct_poses_and_none_of_another_instance():
    masks = np.zeros((5, 40, 60), bool)
    masks[[0, 1, 3, 4], 5:25, 5:25] = True  # poses 0, 1, 3, 4: one instance
    masks[2, 10:30, 35:55] = True  # pose 2: another
    far = np.array([0.0, 0.0, 700.0])
    turned = axis_angle_to_matrix([0.0, 1.0, 0.0], np.radians(30.0))
    poses = [
        Pose(np.eye(3), far),
        Pose(np.eye(3), far + [1.0, 0.0, 0.0]),  # pose 0 again, within the clustering's reach
        Pose(turned, far),
        Pose(turned, far),  # 30° from pose 0
        Pose(np.eye(3), far + [0.0, 0.0, 80.0]),  # 80 mm deeper
    ]
    ranking = np.array([0.9, 0.85, 0.8, 0.7, 0.6])
    settings = PoseSettings(depth_restart_per_instance=3)
    assert _instance_members(0, poses, ranking, masks, settings, diameter=100.0) == [0, 3, 4]
    assert _instance_members(3, poses, ranking, masks, settings, diameter=100.0) == [3, 0, 4]
    leader_alone = PoseSettings(depth_restart_per_instance=1)
    assert _instance_members(0, poses, ranking, masks, leader_alone, diameter=100.0) == [0]
    with pytest.raises(CornetError, match="depth_restart_per_instance"):
        PoseSettings(depth_restart_per_instance=0)


def test_the_search_restarts_in_depth_the_leading_instances_best_distinct_poses_beside_its_leader(
    tless_models, monkeypatch
):
    import cornet.pose.estimate as estimate

    model, corners, _, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    given: list[list[Pose]] = []
    restart_in_depth = estimate.restart_in_depth

    def recorded(model, poses, *args, **kwargs):
        given.append(list(poses))
        return restart_in_depth(model, poses, *args, **kwargs)

    monkeypatch.setattr(estimate, "restart_in_depth", recorded)
    for count in (1, 3):  # one search each, one call of the restarts
        settings = PoseSettings(depth_restart_per_instance=count, mirrored_search=False, stop_when_clear=False)
        estimate_poses(model, corners, detected, image, CAMERA, settings)
    leaders, with_members = given
    assert len(leaders) in (1, 2)  # the best ranked with the colour separation, and without it
    assert len(leaders) < len(with_members) <= 3 * len(leaders)
    for a, b in zip(leaders, with_members, strict=False):  # the leaders first, as they were
        assert np.array_equal(a.matrix(), b.matrix())


def test_the_corner_cost_grows_with_the_distance_of_the_apexes_and_counts_each_detection_at_most_nine(tless_models):
    model = tless_models[26]
    corners = extract_corners(model)
    pose = Pose(axis_angle_to_matrix([0.3, 1.0, 0.2], 1.0), np.array([0.0, 0.0, 700.0]))
    detected = project(corners.apex[facing_corners(corners, pose)], pose, CAMERA)
    costs = [apex_cost(corners, detected, Pose(pose.R, pose.t + [dx, 0.0, 0.0]), CAMERA, 2.0) for dx in (0, 1, 3, 300)]
    assert costs[0] < 1e-9 < costs[1] < costs[2] < costs[3] == pytest.approx(9.0 * len(detected))


def test_same_input_same_output(tless_models):
    model, corners, _, image, detected = _eight_precise_corners_among_eight_outliers(tless_models)
    first = estimate_poses(model, corners, detected, image, CAMERA)
    second = estimate_poses(model, corners, detected, image, CAMERA)
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        assert np.array_equal(a.pose.matrix(), b.pose.matrix()) and a.score == b.score


def test_bad_inputs(tless_models):
    model = tless_models[20]
    corners = extract_corners(model)
    image = np.zeros((540, 720, 3), np.uint8)
    round_part = cylinder()
    with pytest.raises(CornetError, match="no corners"):
        estimate_poses(round_part, extract_corners(round_part), np.zeros((1, 7, 2)), image, CAMERA)
    assert estimate_poses(model, corners, np.zeros((0, 7, 2)), image, CAMERA) == []
    nan = np.full((2, 7, 2), 100.0)
    nan[1, 3, 0] = np.nan
    with pytest.raises(CornetError, match=r"detections \[1\].*non-finite"):
        estimate_poses(model, corners, nan, image, CAMERA)
    with pytest.raises(GeometryError, match="camera is 720x540"):
        estimate_poses(model, corners, np.zeros((1, 7, 2)), np.zeros((480, 640, 3), np.uint8), CAMERA)


def test_a_single_corner_with_short_arms_is_brought_back_to_its_depth_by_the_restarts(tless_models):
    # A detector whose arms come out short (0.85 of the labels', as the shipped one's on its
    # training objects): one corner's PnP puts the object too far, and the edges leave it there.
    model = tless_models[8]
    corners = extract_corners(model)
    rng = np.random.default_rng(2)
    pose = _random_pose(rng)
    image = _scene(model, pose, rng).rgb
    detected = _visible_detections(model, corners, pose, rng, 1.0, 1, arm_noise=2.0)
    detected[:, 1:] = detected[:, :1] + 0.85 * (detected[:, 1:] - detected[:, :1])

    def error(restarts: tuple[float, ...]) -> float:
        # The budgets before 2026-12-20's (160 scored where, as here, no pose has two inliers)
        # and one pass of the image refinement's rounds: with 36 poses refined against the
        # image, or with two passes, a pose lands at the right depth without the restarts, and
        # the scene no longer tests them.
        settings = PoseSettings(spacing=SPACING, depth_restarts=restarts, max_refined=256, max_scored=160,
                                image_refine_top=12, image_refine=ImageRefineSettings(passes=1))  # fmt: skip
        return _add(model, estimate_poses(model, corners, detected, image, CAMERA, settings)[0].pose, pose)

    assert error(()) > 0.05 * model.diameter  # the scene is one where the restarts matter
    assert error(PoseSettings().depth_restarts) < 0.01 * model.diameter


def test_one_thread_and_two_find_the_same_poses_to_the_last_digit(tless_models):
    from cornet.threads import get_threads, set_threads

    model = tless_models[26]
    corners = extract_corners(model)
    rng = np.random.default_rng(5)
    pose = _random_pose(rng)
    image = _scene(model, pose, rng).rgb
    detected = np.concatenate([_visible_detections(model, corners, pose, rng, 2.0, 8, 6.0), _outliers(rng, 8)])
    before = get_threads()
    try:
        results = []
        for count in (1, 2):
            set_threads(count)
            results.append(estimate_poses(model, corners, detected, image, CAMERA, PoseSettings(spacing=SPACING)))
    finally:
        set_threads(before)
    one, two = results
    assert len(one) == len(two) > 0
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a.pose.matrix(), b.pose.matrix()) and a.score == b.score
        assert np.array_equal(a.inlier_detections, b.inlier_detections)


def _precise_corners_of_a_wrong_pose(model, corners):
    """A scene of T-LESS 26 with six precise corners of a pose 25° and some 15% of the
    diameter off and two of the true one: (true pose, image, detections)."""
    rng = np.random.default_rng(2)
    pose = _random_pose(rng)
    image = _scene(model, pose, rng).rgb
    wrong = Pose(
        axis_angle_to_matrix(rng.normal(size=3), np.radians(25)) @ pose.R,
        pose.t + np.r_[rng.normal(0, 0.15 * model.diameter, 2), 0],
    )
    true_corners = _visible_detections(model, corners, pose, rng, 1.0, 2)
    detected = rng.permutation(np.concatenate([true_corners, _visible_detections(model, corners, wrong, rng, 1.0, 6)]))
    return pose, image, detected


def test_a_wrong_pose_explaining_more_corners_loses_to_the_true_one_once_the_colours_count(tless_models):
    # The wrong pose's outline crosses the object and the plane's texture, and its gradient
    # score discounted by the share of corners it explains beats the true pose's; its
    # silhouette separates the colours far worse. The corners decide every refinement here
    # (the image, let overrule them, brings the wrong pose home: the test below). One search's
    # ranking: with the mirrored search beside it, the true pose wins here without the colours too.
    model = tless_models[26]
    corners = extract_corners(model)
    pose, image, detected = _precise_corners_of_a_wrong_pose(model, corners)
    corners_decide = ImageRefineSettings(image_overrules_corners_by=None)
    errors = {}
    for exponent in (0.0, 1.0):
        settings = PoseSettings(spacing=SPACING, separation_exponent=exponent, image_refine=corners_decide,
                                mirrored_search=False, stop_when_clear=False)  # fmt: skip
        best = estimate_poses(model, corners, detected, image, CAMERA, settings)[0]
        errors[exponent] = _add(model, best.pose, pose) / model.diameter
        assert 0 <= best.separation <= 1
    assert errors[1.0] < 0.05 and errors[0.0] > 0.3


def test_a_wrong_pose_fitting_more_corners_is_refined_onto_the_truth_where_the_image_prefers_it_by_far(
    tless_models,
):
    # The same scene, ranked without the colours: the corners alone leave the wrong pose on
    # top (above); the image, which prefers the truth by far, overrules them.
    model = tless_models[26]
    corners = extract_corners(model)
    pose, image, detected = _precise_corners_of_a_wrong_pose(model, corners)
    # Every search: without the colours, confidences are not on the scale clear_confidence
    # was chosen on, and the cheap search's wrong pose would pass for clear.
    settings = PoseSettings(spacing=SPACING, separation_exponent=0.0, stop_when_clear=False)
    best = estimate_poses(model, corners, detected, image, CAMERA, settings)[0]
    assert _add(model, best.pose, pose) / model.diameter < 0.05
