"""Refinement of a pose against the image's edges (``cornet.pose.image_refine``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cornet.corners import PERMUTATIONS, extract_corners
from cornet.errors import CornetError
from cornet.eval.metrics import add_symmetric
from cornet.geometry import Camera, Pose, axis_angle_to_matrix, project, random_rotation
from cornet.pose import image_refine
from cornet.pose.image_refine import (
    CornerEvidence,
    ImageRefineSettings,
    consistent_with_corners,
    contour_points,
    gauss_newton_steps,
    refine_poses_to_image,
    refine_to_image,
    refine_where_better,
    search_edges,
    search_outline_by_colour,
    view_change,
)
from cornet.pose.ransac import refine_poses
from cornet.pose.refinement_memo import RefinementMemo
from cornet.pose.score import image_gradients, score_poses
from cornet.pose.simulate import facing_corners, noisy_detections
from cornet.render import RenderObject, TexturedPlane, get_renderer
from cornet.symmetry import find_symmetries
from cornet.synth.textures import random_texture

K = np.array([[1075.65, 0.0, 360.0], [0.0, 1073.9, 270.0], [0.0, 0.0, 1.0]])
CAMERA = Camera(K, 720, 540)


def _scene(model, rng, textured=True):
    pose = Pose(random_rotation(rng), np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(650, 750)]))
    plane = None
    if textured:
        plane = TexturedPlane(
            random_texture(rng, 256), Pose(np.eye(3), [0.0, 0.0, pose.t[2] + 300]), size=(3000, 3000), repeat=4
        )
    image = get_renderer().render([RenderObject(model, pose)], CAMERA, plane=plane).rgb
    return pose, image


def _perturbed(pose: Pose, rng, degrees: float, share: float, diameter: float) -> Pose:
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    R = axis_angle_to_matrix(rng.normal(size=3), np.radians(degrees)) @ pose.R
    return Pose(R, pose.t + share * diameter * direction)


def _error(model, a: Pose, b: Pose) -> float:
    points = model.sample_points(1000, seed=0)
    return add_symmetric(a.R, a.t, b.R, b.t, points, find_symmetries(model).discrete) / model.diameter


def test_an_edge_across_a_line_is_found_at_its_offset():
    # A vertical step edge at x = 100.5: gradient along x, peaking between columns 100 and 101.
    image = np.zeros((60, 200, 3), np.uint8)
    image[:, 101:] = 200
    gradient = image_gradients(image)
    points = np.array([[95.0, 30.0], [108.0, 20.0]])
    normals = np.array([[1.0, 0.0], [-1.0, 0.0]])
    offsets, strength = search_edges(gradient, points, normals, 10)
    assert offsets == pytest.approx([5.5, 7.5], abs=0.3)
    assert np.all(strength > 0)


def test_an_outline_beside_a_stronger_edge_inside_the_object_is_placed_by_its_colours():
    # Pink background up to x = 99, the object from x = 100: a lit grey face, then from
    # x = 108 a dark one. The crease between the faces is twice the outline's contrast.
    image = np.full((60, 200, 3), (200, 130, 150), np.uint8)
    image[:, 100:108] = 200
    image[:, 108:] = 60
    gradient = image_gradients(image)
    points = np.stack([np.full(40, 100.0), np.arange(10.0, 50.0)], axis=1)  # the object's outermost pixels
    normals = np.tile([1.0, 0.0], (40, 1))  # into the object
    by_gradient, _ = search_edges(gradient, points, normals, 10)
    assert by_gradient == pytest.approx(np.full(40, 7.5), abs=0.3)  # the crease at x = 107.5
    by_colour, contrast = search_outline_by_colour(image, gradient, points, normals, 10)
    assert by_colour == pytest.approx(np.full(40, -0.5), abs=0.3)  # the outline at x = 99.5
    assert np.all(contrast > 0.5)


def test_colours_that_do_not_separate_give_no_contrast():
    image = np.full((60, 200, 3), 128, np.uint8)
    image[:, 100:] = 130  # the same colour bin on both sides: an edge colour cannot place
    points = np.stack([np.full(40, 100.0), np.arange(10.0, 50.0)], axis=1)
    _, contrast = search_outline_by_colour(image, image_gradients(image), points, np.tile([1.0, 0.0], (40, 1)), 10)
    assert np.all(contrast < 0.1)


def test_a_line_that_leaves_the_image_is_left_to_the_gradient():
    image = np.full((60, 200, 3), (200, 130, 150), np.uint8)
    image[:, 100:] = 60
    points = np.stack([np.full(40, 100.0), np.arange(10.0, 50.0)], axis=1)
    points[-1] = [196.0, 30.0]  # this line runs past x = 199
    normals = np.tile([1.0, 0.0], (40, 1))
    normals[-1] = [-1.0, 0.0]
    _, contrast = search_outline_by_colour(image, image_gradients(image), points, normals, 10)
    assert np.all(contrast[:-1] > 0.5) and contrast[-1] == 0.0


def test_each_outline_sample_knows_how_far_the_object_runs_on_along_its_line(tless_models):
    model = tless_models[20]  # its pins are a few pixels thick
    pose = Pose(axis_angle_to_matrix([0.2, 1.0, 0.1], 1.2), np.array([5.0, 0.0, 650.0]))
    contour = contour_points(model, pose, CAMERA, (240, 180), 300)
    silhouette = get_renderer().render_depth_normals([model], [pose], [CAMERA])[0][0] > 0

    def inside(offsets: np.ndarray) -> np.ndarray:
        p = np.rint(contour.image_points + offsets[:, None] * contour.normals).astype(int)
        return silhouette[p[:, 1], p[:, 0]]

    ends = contour.thickness < 0.8 * contour.thickness.max()  # the object ends within reach
    assert ends.sum() > 20
    assert inside(0.5 * contour.thickness).mean() > 0.9
    assert inside(contour.thickness + 2.0)[ends].mean() < 0.2  # just past the far side: background


def test_outline_samples_moved_to_a_nearby_pose_lie_on_the_outline_rendered_there(tless_models):
    model = tless_models[26]
    pose = Pose(axis_angle_to_matrix([0.4, 1.0, 0.2], 1.1), np.array([10.0, 5.0, 700.0]))
    # Rolled by 30° about the line of sight (the outline turns with the image, its directions
    # too), then turned by 3° and shifted a little (the outline itself changes a little).
    centre = pose.apply(np.mean(model.bounding_box, axis=0)[None])[0]
    roll = axis_angle_to_matrix(centre / np.linalg.norm(centre), np.radians(30))
    turn = axis_angle_to_matrix([1.0, -0.3, 0.5], np.radians(3))
    near = Pose(turn @ roll @ pose.R, roll @ (pose.t - centre) + centre + [3.0, -2.0, 8.0])
    stale = contour_points(model, pose, CAMERA, (240, 180), 300)
    moved = stale.moved(near, CAMERA)
    fresh = contour_points(model, near, CAMERA, (240, 180), 300)
    gaps = np.linalg.norm(moved.image_points[:, None] - fresh.image_points[None], axis=2)
    nearest = gaps.argmin(axis=1)
    assert np.median(gaps.min(axis=1)) < 1.0  # pixels
    agree = np.einsum("nk,nk->n", moved.normals, fresh.normals[nearest])
    unturned = np.einsum("nk,nk->n", stale.normals, fresh.normals[nearest])
    # (a pixel outline's directions are themselves ~10° rough: cos 10° = 0.985; cos 30° = 0.87)
    assert np.median(agree) > 0.95 > 0.9 > np.median(unturned)
    # Not moved, they are where they were.
    assert np.median(np.linalg.norm(stale.image_points[:, None] - fresh.image_points[None], axis=2).min(axis=1)) > 2.0


def test_the_view_changes_as_the_camera_moves_around_the_model_not_as_it_turns_on_its_axis(tless_models):
    model = tless_models[26]
    pose = Pose(axis_angle_to_matrix([0.4, 1.0, 0.2], 1.1), np.array([0.0, 0.0, 700.0]))
    centre = pose.apply(np.mean(model.bounding_box, axis=0)[None])[0]
    rolled = axis_angle_to_matrix(centre / np.linalg.norm(centre), np.radians(40))  # about the line of sight
    turned = axis_angle_to_matrix([0.0, 1.0, 0.0], np.radians(5))  # about the model's centre
    assert view_change(model, pose, Pose(rolled @ pose.R, rolled @ (pose.t - centre) + centre)) < 1e-9
    around = Pose(turned @ pose.R, turned @ (pose.t - centre) + centre)
    assert view_change(model, pose, around) == pytest.approx(2 * np.sin(np.radians(2.5)), rel=1e-6)


def test_poses_refined_in_step_end_where_each_refined_alone_ends(tless_models):
    model = tless_models[8]
    rng = np.random.default_rng(3)
    pose, image = _scene(model, rng)
    gradient = image_gradients(image)
    starts = [_perturbed(pose, rng, 4.0, 0.03, model.diameter) for _ in range(4)]
    unmerged = ImageRefineSettings(merge_within=None)
    together = refine_poses_to_image(model, starts, gradient, CAMERA, unmerged, image=image)
    for start, result in zip(starts, together, strict=True):
        alone = refine_to_image(model, start, gradient, CAMERA, unmerged, image=image)
        # Rendered together, each in its own tile: the same up to the rasteriser's rounding,
        # which the choice of lines may carry to a tenth of a millimetre.
        assert _error(model, result, alone) < 0.003
        assert _error(model, result, pose) < 0.7 * _error(model, start, pose)


def test_poses_that_meet_while_refined_in_step_follow_one_another(tless_models, monkeypatch):
    import cornet.pose.image_refine as image_refine

    model = tless_models[8]
    rng = np.random.default_rng(3)
    pose, image = _scene(model, rng)
    gradient = image_gradients(image)
    start = _perturbed(pose, rng, 4.0, 0.03, model.diameter)
    twin = _perturbed(start, rng, 0.2, 0.0005, model.diameter)
    twins = [start, twin, _perturbed(pose, rng, 4.0, 0.03, model.diameter)]
    rendered = []
    rendered_outlines = image_refine._rendered_outlines

    def counted(model, poses, *rest):
        rendered.append(len(poses))
        return rendered_outlines(model, poses, *rest)

    monkeypatch.setattr(image_refine, "_rendered_outlines", counted)
    merged = refine_poses_to_image(model, twins, gradient, CAMERA, image=image)
    merged_renders = sum(rendered)
    rendered.clear()
    apart = refine_poses_to_image(model, twins, gradient, CAMERA, ImageRefineSettings(merge_within=None), image=image)
    assert merged[1] is merged[0]  # the twin followed its leader from the first round on
    assert all(_error(model, m, a) < 0.003 for m, a in zip(merged, apart, strict=True))
    assert _error(model, merged[0], pose) < 0.7 * _error(model, start, pose)
    assert merged_renders < sum(rendered)


def test_gauss_newton_recovers_a_small_shift_from_exact_correspondences(tless_models):
    model = tless_models[8]
    pose = Pose(axis_angle_to_matrix([1.0, 0.5, 0.2], 1.0), np.array([10.0, -5.0, 700.0]))
    contour = contour_points(model, pose, CAMERA, (240, 180), 300)
    assert len(contour.model_points) > 100
    start = Pose(axis_angle_to_matrix([0.0, 1.0, 0.0], np.radians(2)) @ pose.R, pose.t + [4.0, -3.0, 10.0])
    current = start
    for _ in range(5):  # the true image positions as targets, each along the line's normal
        moved = contour_points(model, current, CAMERA, (240, 180), 300)
        truth = pose.apply(moved.model_points)
        targets = truth[:, :2] / truth[:, 2:] * [CAMERA.fx, CAMERA.fy] + [CAMERA.cx, CAMERA.cy]
        one_pose = np.zeros(len(targets), int)
        (current,) = gauss_newton_steps([current], moved.model_points, targets, moved.normals, one_pose, CAMERA, 1e9)
    assert _error(model, current, pose) < 0.1 * _error(model, start, pose)


@pytest.mark.parametrize("obj_id", [7, 8])
@pytest.mark.parametrize("by_colour", [False, True])
def test_a_pose_off_by_a_few_degrees_and_millimetres_converges_back(tless_models, obj_id, by_colour):
    model = tless_models[obj_id]
    rng = np.random.default_rng(obj_id)
    for _ in range(3):
        pose, image = _scene(model, rng)
        start = _perturbed(pose, rng, 6.0, 0.04, model.diameter)
        refined = refine_to_image(model, start, image_gradients(image), CAMERA, image=image if by_colour else None)
        assert _error(model, refined, pose) < 0.7 * _error(model, start, pose)
        assert _error(model, refined, pose) < 0.03


def test_a_pose_one_pass_leaves_short_of_the_edges_is_brought_home_by_the_second(tless_models):
    # T-LESS 7, 15° and 10% of the diameter off: one pass of the rounds ends 15% off, the
    # narrow last rounds no longer reaching the edges; the wide rounds of a second pass do.
    model = tless_models[7]
    rng = np.random.default_rng(7)
    pose, image = _scene(model, rng)
    start = _perturbed(pose, rng, 15.0, 0.1, model.diameter)
    gradient = image_gradients(image)
    one_pass = refine_to_image(model, start, gradient, CAMERA, ImageRefineSettings(passes=1), image)
    assert _error(model, one_pass, pose) > 0.1
    assert ImageRefineSettings().passes == 2
    assert _error(model, refine_to_image(model, start, gradient, CAMERA, image=image), pose) < 0.03


def test_later_passes_go_on_only_from_the_poses_whose_first_pass_scored_best(tless_models, monkeypatch):
    # The start of the test above beside two far-off ones: with later_passes_top=1 the second
    # pass refines the one whose first pass scored best, and still brings it home.
    model = tless_models[7]
    rng = np.random.default_rng(7)
    pose, image = _scene(model, rng)
    starts = [_perturbed(pose, rng, 15.0, 0.1, model.diameter)]
    starts += [_perturbed(pose, rng, 40.0, 0.3, model.diameter) for _ in range(2)]
    gradient = image_gradients(image)
    scores, _, _ = score_poses(model, starts, image, CAMERA, gradients=gradient)
    refined_counts = []
    refine = image_refine.refine_poses_by_pass

    def counted(model, poses, *args, **kwargs):
        refined_counts.append(len(poses))
        return refine(model, poses, *args, **kwargs)

    monkeypatch.setattr(image_refine, "refine_poses_by_pass", counted)
    settings = ImageRefineSettings(later_passes_top=1)
    kept, *_ = refine_where_better(model, starts, scores, image, gradient, CAMERA, settings)
    assert refined_counts == [3, 1]
    assert _error(model, kept[0], pose) < 0.03

    # An earlier search refined the near start through both passes: that refinement serves as
    # it is, only the two others get a first pass, and none a second.
    refined_counts.clear()
    memo = RefinementMemo(settings.merge_within)
    refine_where_better(model, starts[:1], scores[:1], image, gradient, CAMERA, settings, memo=memo)
    again, *_ = refine_where_better(model, starts, scores, image, gradient, CAMERA, settings, memo=memo)
    assert refined_counts == [1, 2]
    assert _error(model, again[0], pose) < 0.03


def test_later_passes_from_fewer_than_one_pose_are_refused():
    with pytest.raises(CornetError, match="later_passes_top must be 1 or more"):
        ImageRefineSettings(later_passes_top=0)


def test_refinement_passes_below_one_are_refused():
    with pytest.raises(CornetError, match="passes must be 1 or more"):
        ImageRefineSettings(passes=0)


@pytest.mark.parametrize("margin", [-0.1, float("nan"), float("inf")])
def test_a_negative_or_non_finite_margin_for_the_image_to_overrule_the_corners_is_refused(margin):
    with pytest.raises(CornetError, match="image_overrules_corners_by must be 0 or more and finite"):
        ImageRefineSettings(image_overrules_corners_by=margin)


def test_refinement_never_turns_a_correct_pose_into_a_wrong_one(tless_models):
    # Correct poses (exact, and a little off) of three objects in cluttered scenes: refined
    # and kept where the image agrees better, as the pose search does, they stay correct.
    for obj_id in (8, 20, 26):
        model = tless_models[obj_id]
        rng = np.random.default_rng(10 + obj_id)
        pose, image = _scene(model, rng)
        gradient = image_gradients(image)
        starts = [pose, *(_perturbed(pose, rng, a, s, model.diameter) for a, s in ((2.0, 0.02), (4.0, 0.04)))]
        scores, _, _ = score_poses(model, starts, image, CAMERA, gradients=gradient)
        kept, kept_scores, *_ = refine_where_better(model, starts, scores, image, gradient, CAMERA)
        assert np.all(kept_scores >= scores)
        for start, result in zip(starts, kept, strict=True):
            # Edges fix depth weakly: a kept pose may move a little, never out of the 10% band.
            assert _error(model, result, pose) < 0.1, (obj_id, _error(model, start, pose))


def _evidence(corners, pose: Pose, rng, apex_sigma: float, arm_sigma: float, count: int):
    """Evidence of ``count`` facing corners detected with noise, all inliers, matched right."""
    chosen = rng.permutation(facing_corners(corners, pose))[:count]
    detected = noisy_detections(corners, chosen, pose, CAMERA, 20.0, rng, apex_sigma, arm_sigma)
    # noisy_detections orders each detection at random: put it back in the corner's order
    control = corners.control_points(20.0)[chosen]
    image = project(control, pose, CAMERA)
    ordered = np.stack([min((d[o] for o in PERMUTATIONS), key=lambda x: np.abs(x - i).sum())
                        for d, i in zip(detected, image, strict=True)])  # fmt: skip
    inliers = np.ones(len(chosen), bool)
    return CornerEvidence(corners, ordered[:, 0], inliers, control, ordered)


def test_precise_corners_refuse_a_drift_in_depth_that_edges_allow(tless_models):
    model = tless_models[8]
    corners = extract_corners(model)
    pose = Pose(axis_angle_to_matrix([1.0, 0.3, 0.2], 1.1), np.array([10.0, -5.0, 700.0]))
    evidence = _evidence(corners, pose, np.random.default_rng(1), 0.5, 0.5, 15)
    drifted = Pose(pose.R, pose.t * 1.01)  # 7 mm further: the outline moves by a fraction of a pixel
    precise = (0.5, 0.5)  # the detector's noise, as the search is told it
    assert consistent_with_corners(pose, pose, evidence, CAMERA, precise)
    assert not consistent_with_corners(pose, drifted, evidence, CAMERA, precise)


@pytest.mark.parametrize("count", [2, 5])
def test_corners_fitted_closely_do_not_refuse_a_pose_the_detectors_noise_allows_but_refuse_one_beyond(
    tless_models, count
):
    # A pose fitted to a few corners, the ones RANSAC found it fits best, puts their apexes
    # within a pixel or two of the detections, whatever the detector's noise: their residuals
    # understate it, and the detector's noise (the shipped one's, by default: 3.5 px) is
    # assumed instead. Here the fit is exact.
    model = tless_models[8]
    corners = extract_corners(model)
    pose = Pose(axis_angle_to_matrix([1.0, 0.3, 0.2], 1.1), np.array([10.0, -5.0, 700.0]))
    facing = facing_corners(corners, pose)
    apexes = project(corners.apex[facing], pose, CAMERA)
    gaps = np.linalg.norm(apexes[:, None] - apexes[None], axis=2) + np.eye(len(facing)) * 1e9
    chosen = facing[np.argsort(-gaps.min(axis=1))[:count]]  # corners with no other apex near
    # Over 20 px from any other apex: shifted 12 px, each detection still matches its own corner.
    assert np.sort(gaps.min(axis=1))[-count] > 20.0
    control = corners.control_points(20.0)[chosen]
    image_points = project(control, pose, CAMERA)
    evidence = CornerEvidence(corners, image_points[:, 0], np.ones(count, bool), control, image_points)
    pixel_mm = pose.t[2] / CAMERA.fx

    def shifted(pixels: float) -> Pose:
        return Pose(pose.R, pose.t + [pixels * pixel_mm, 0.0, 0.0])

    assert consistent_with_corners(pose, shifted(4.5), evidence, CAMERA)
    assert not consistent_with_corners(pose, shifted(12.0), evidence, CAMERA)


def test_where_the_last_pass_goes_further_than_the_corners_allow_an_earlier_pass_end_is_kept(
    tless_models, monkeypatch
):
    # The first pass ends 4° and 4% of the diameter off the truth, where six precise corners
    # were detected; the second ends on the truth, which scores best and which they refuse.
    model = tless_models[8]
    corners = extract_corners(model)
    rng = np.random.default_rng(7)
    truth, image = _scene(model, rng)
    first_end = _perturbed(truth, rng, 4.0, 0.04, model.diameter)
    start = _perturbed(first_end, rng, 1.0, 0.01, model.diameter)
    evidence = _evidence(corners, first_end, rng, 0.3, 0.3, 6)
    gradient = image_gradients(image)
    scores, _, _ = score_poses(model, [truth, first_end, start], image, CAMERA, gradients=gradient)
    assert scores[0] > scores[1] > scores[2]
    # The corners decide alone here (the truth beats the start by more than the image's
    # default margin to overrule them).
    precise = ImageRefineSettings(corner_noise_px=(0.5, 0.5), image_overrules_corners_by=None)
    assert not consistent_with_corners(start, truth, evidence, CAMERA, precise.corner_noise_px)

    def two_passes(model, poses, *args, **kwargs):
        return [[first_end], [truth]]

    monkeypatch.setattr("cornet.pose.image_refine.refine_poses_by_pass", two_passes)
    kept, kept_scores, replaced, *_ = refine_where_better(
        model, [start], scores[2:], image, gradient, CAMERA, precise, evidence=[evidence]
    )
    assert replaced[0] and kept[0] is first_end
    assert kept_scores[0] == pytest.approx(scores[1], abs=1e-4)  # scored in another batch


def test_rough_corners_matched_to_the_wrong_corners_do_not_refuse_the_truth(tless_models):
    # A pose found with some detections matched to neighbouring CAD corners fits those matches
    # better than the truth does (here enough to fail a test under its matches, χ² growth 22):
    # judged by each pose's own matches, the truth explains the detected apexes as well.
    model = tless_models[8]
    corners = extract_corners(model)
    pose = Pose(axis_angle_to_matrix([1.0, 0.3, 0.2], 1.1), np.array([10.0, -5.0, 700.0]))
    right = _evidence(corners, pose, np.random.default_rng(3), 2.0, 14.0, 12)
    apexes = right.model_points[:3, 0]
    wrong_corners = [np.argsort(np.linalg.norm(corners.apex - a, axis=1))[1] for a in apexes]  # the nearest other
    model_points = right.model_points.copy()
    model_points[:3] = corners.control_points(20.0)[wrong_corners]
    fitted = refine_poses(pose.R[None], pose.t[None], model_points[None, :, 0], right.image_points[None, :, 0],
                          np.ones((1, 12)), CAMERA)  # fmt: skip
    start = Pose(fitted[0][0], fitted[1][0])
    matched_errors = [np.sum((project(model_points[:, 0], p, CAMERA) - right.detected) ** 2) for p in (start, pose)]
    assert matched_errors[0] < matched_errors[1]  # under the wrong matches, the truth looks worse
    evidence = CornerEvidence(right.corners, right.detected, right.inliers, model_points,
                              right.image_points)  # fmt: skip
    assert consistent_with_corners(start, pose, evidence, CAMERA)


def test_a_wrong_pose_refined_does_not_outscore_the_right_one(tless_models):
    model = tless_models[8]
    rng = np.random.default_rng(3)
    pose, image = _scene(model, rng)
    gradient = image_gradients(image)
    wrong = Pose(axis_angle_to_matrix([0.3, 1.0, 0.2], np.radians(60)) @ pose.R, pose.t + [20.0, 0.0, 30.0])
    candidates = [refine_to_image(model, p, gradient, CAMERA) for p in (pose, wrong)]
    scores, _, _ = score_poses(model, candidates, image, CAMERA, gradients=gradient)
    assert scores[0] > scores[1]


def test_a_refinement_the_image_prefers_by_far_is_kept_though_the_corners_refuse_it(tless_models, monkeypatch):
    # A wrong pose, 20° and 15% of the diameter off, found from twelve detections that all
    # fit it: among false detections, chance matches. Refined onto the truth, it explains
    # them far worse, and the corners refuse it; the image prefers it by far more than the
    # margin, and it is kept.
    model = tless_models[8]
    corners = extract_corners(model)
    rng = np.random.default_rng(5)
    truth, image = _scene(model, rng)
    start = _perturbed(truth, rng, 20.0, 0.15, model.diameter)
    evidence = _evidence(corners, start, rng, 2.0, 9.0, 12)
    gradient = image_gradients(image)
    scores, _, _ = score_poses(model, [truth, start], image, CAMERA, gradients=gradient)
    settings = ImageRefineSettings()
    assert scores[0] - scores[1] > settings.image_overrules_corners_by
    assert not consistent_with_corners(start, truth, evidence, CAMERA, settings.corner_noise_px)
    monkeypatch.setattr("cornet.pose.image_refine.refine_poses_by_pass", lambda *args, **kwargs: [[truth]])

    def kept(settings: ImageRefineSettings) -> Pose:
        poses, _, replaced, *_ = refine_where_better(
            model, [start], scores[1:], image, gradient, CAMERA, settings, evidence=[evidence]
        )
        assert replaced[0] == (poses[0] is truth)
        return poses[0]

    assert kept(settings) is truth
    assert kept(replace(settings, image_overrules_corners_by=None)) is start
    # A margin above what the image gains: the corners decide again.
    assert kept(replace(settings, image_overrules_corners_by=float(scores[0] - scores[1]) + 0.01)) is start
