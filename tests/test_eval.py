"""Evaluation: metrics with known answers, the BOP reader and results CSV, reports."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import trimesh

from cornet.assets import TLESS_MODELS
from cornet.data.bop import BopDataset
from cornet.eval.bop_results import Estimate, read_results, write_results
from cornet.eval.conventions import ad_convention
from cornet.eval.metrics import add, adi, mask_iou, mspd, mssd, vsd
from cornet.eval.report import target_rows, write_report
from cornet.eval.score import average_recalls, evaluation_points, score_estimates
from cornet.geometry import Pose, axis_angle_to_matrix
from cornet.io import InputError
from cornet.mesh import box_mesh, read_vertices
from cornet.synth.dataset import SynthJob, synthesize
from cornet.synth.scene import SceneSettings

PTS = box_mesh((60, 40, 20)).sample_points(3000, seed=1)
I3, ZERO = np.eye(3), np.zeros(3)


def test_identity_pose_has_zero_add():
    assert add(I3, ZERO, I3, ZERO, PTS) == 0.0


def test_translation_by_d_gives_add_d():
    assert add(I3, np.array([3.0, 4.0, 0.0]), I3, ZERO, PTS) == pytest.approx(5.0)


def test_half_turn_of_a_symmetric_object_has_zero_adi_and_positive_add():
    R = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), math.pi)  # the box maps onto itself
    dense = box_mesh((60, 40, 20)).sample_points(20000, seed=2)
    assert adi(R, ZERO, I3, ZERO, dense) < 0.6  # nearest neighbours of samples: near 0, not exactly
    assert add(R, ZERO, I3, ZERO, dense) > 20.0


def test_mssd_and_mspd_on_hand_made_cases():
    points = np.array([[10.0, 0, 0], [-10.0, 0, 0], [0, 5.0, 0]])
    t = np.array([0.0, 0.0, 1000.0])
    half_turn = axis_angle_to_matrix([0, 0, 1.0], math.pi)
    symmetry = np.eye(4)
    symmetry[:3, :3] = half_turn
    assert mssd(I3, t, I3, t, points, []) == 0.0
    # Turned by 180° about z, the x points swap (20 mm apart) and the y point moves 10 mm ...
    assert mssd(half_turn, t, I3, t, points, []) == pytest.approx(20.0)
    # ... but if that half turn is a symmetry of the model, the estimate is exact.
    assert mssd(half_turn, t, I3, t, points, [symmetry]) == pytest.approx(0.0, abs=1e-9)
    K = np.array([[1000.0, 0, 320], [0, 1000.0, 240], [0, 0, 1]])
    # 2 mm sideways at 1 m is 2 px at f = 1000 px.
    assert mspd(I3, t + [2.0, 0, 0], I3, t, K, points, []) == pytest.approx(2.0)


def test_identical_silhouettes_have_iou_one():
    mask = np.zeros((10, 10), bool)
    mask[2:6, 3:8] = True
    assert mask_iou(mask, mask) == 1.0
    assert mask_iou(mask, np.roll(mask, 2, axis=1)) == pytest.approx(12 / 28)


def test_vsd_is_zero_for_equal_depths_and_one_when_far():
    depth = np.full((8, 8), 500.0, np.float32)
    visible = np.ones((8, 8), bool)
    assert np.allclose(vsd(depth, depth, depth, visible, 15.0, [5.0]), 0.0)
    assert np.allclose(vsd(depth + 30, depth, depth, visible, 15.0, [5.0]), 1.0)


@pytest.fixture(scope="module")
def test_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "tless_like"
    settings = SceneSettings(
        objects=(26,), distractors=(19,), instances=(1, 1), distractor_instances=(1, 1),
        primitives=(0, 0), occlusion="none", label_corners=False,
    )  # fmt: skip
    job = SynthJob(settings, images=4, seed=5, images_per_scene=4, split="test_primesense")
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    return BopDataset(out, "test_primesense")


def test_synthetic_test_set_reads_as_a_bop_dataset(test_set):
    assert test_set.scene_ids == [0]
    assert test_set.object_ids == [19, 26]
    records = test_set.images(0)
    assert len(records) == 4
    assert {g.obj_id for r in records for g in r.gts} == {19, 26}
    assert all(g.visib_fract is not None and g.bbox_visib is not None for r in records for g in r.gts)
    assert test_set.models_info[26].diameter == pytest.approx(test_set.model(26).diameter)


def test_written_and_scored_csv_gives_the_expected_recall(test_set, tmp_path):
    diameter = test_set.models_info[26].diameter
    estimates = []
    for record in test_set.images(0):
        gt = next(g for g in record.gts if g.obj_id == 26)
        shift = 0.0 if record.im_id < 2 else 0.17 * diameter  # two exact, two off by 17%
        estimates.append(Estimate(0, record.im_id, 26, 0.9, Pose(gt.pose.R, gt.pose.t + [shift, 0, 0]), 0.5))
    path = write_results(tmp_path / "method_tless-test.csv", estimates)
    back = read_results(path)
    assert len(back) == 4 and np.allclose(back[2].pose.t, estimates[2].pose.t, atol=1e-4)
    scores = score_estimates(test_set, back, [(0, 26)], min_visib=0.0)
    assert len(scores.instances) == 4 and len(scores.images) == 4
    (row,) = target_rows(scores, [(0, 26)])
    assert row.per_instance.ad_all == (50.0, 100.0, 100.0)  # the shifted two: wrong at 10%, right at 20%, 30%
    assert row.per_image.ad_all == (50.0, 100.0, 100.0)  # one instance per image: the same count
    # MSSD of a pure shift is the shift: the shifted two pass 7 of the 10 thresholds 0.05..0.5 (0.2 on).
    assert average_recalls(scores.instances)["ar_mssd"] == pytest.approx(0.5 * 1.0 + 0.5 * 0.7)
    markdown = write_report(tmp_path, scores, [(0, 26)], "test")
    assert "| 00: 26 | 4 |" in markdown and (tmp_path / "recall.png").stat().st_size > 1000
    assert "IoU > 0.4" in markdown and "--symmetric auto" in markdown  # the caption states the conventions


def test_missing_estimates_count_as_misses(test_set):
    scores = score_estimates(test_set, [], [(0, 26)], min_visib=0.0)
    assert len(scores.instances) == 4 and not any(r.found for r in scores.instances)
    assert not any(r.found for r in scores.images)
    assert average_recalls(scores.instances)["ar"] == 0.0


def test_folder_that_is_not_a_bop_dataset_is_refused(tmp_path):
    with pytest.raises(InputError, match="no such dataset folder"):
        BopDataset(tmp_path / "absent")
    (tmp_path / "test_primesense").mkdir()
    with pytest.raises(InputError, match="no models folder"):
        BopDataset(tmp_path, "test_primesense")
    with pytest.raises(InputError, match="no split folder 'test'"):
        BopDataset(tmp_path, "test")


def test_scene_missing_a_file_is_refused(test_set, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(test_set.root, copy)
    (copy / "test_primesense" / "000000" / "scene_gt.json").unlink()
    with pytest.raises(InputError, match=r"missing scene_gt\.json"):
        BopDataset(copy, "test_primesense").images(0)


def test_bad_results_csv_is_refused(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match="not a BOP results CSV"):
        read_results(path)
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0,0 0 0,0.1\n")
    with pytest.raises(InputError, match="line 2"):
        read_results(path)


def _half_turn_estimates(dataset: BopDataset, obj_id: int) -> list[Estimate]:
    """Each instance's pose turned 180° about the model's z: ADD ≈ 75% of T-LESS 26's diameter,
    ADI ≈ 7% (the object is nearly, not exactly, symmetric: its symmetry finder sees none)."""
    half_turn = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), math.pi)
    return [
        Estimate(0, r.im_id, obj_id, 0.9, Pose(g.pose.R @ half_turn, g.pose.t), 0.1)
        for r in dataset.images(0)
        for g in r.gts
        if g.obj_id == obj_id
    ]


def test_tless_objects_are_scored_with_adi_by_default_as_the_bop_toolkit_does(test_set, tmp_path):
    tless = tmp_path / "tless"  # a folder named as BOP names T-LESS
    shutil.copytree(test_set.root, tless)
    dataset = BopDataset(tless, "test_primesense")
    estimates = _half_turn_estimates(dataset, 26)
    scores = score_estimates(dataset, estimates, [(0, 26)], min_visib=0.0)
    assert scores.convention.name == "bop" and all(r.symmetric for r in scores.instances)
    assert target_rows(scores, [(0, 26)])[0].per_instance.ad_all[0] == 100.0
    geometry = score_estimates(dataset, estimates, [(0, 26)], min_visib=0.0, symmetric="auto")
    assert not any(r.symmetric for r in geometry.instances)  # ADD: the half turn is wrong
    assert target_rows(geometry, [(0, 26)])[0].per_instance.ad_all[0] == 0.0
    listed = score_estimates(dataset, estimates, [(0, 26)], min_visib=0.0, symmetric="26")
    assert target_rows(listed, [(0, 26)])[0].per_instance.ad_all[0] == 100.0
    plain = score_estimates(dataset, estimates, [(0, 26)], min_visib=0.0, symmetric="none")
    assert target_rows(plain, [(0, 26)])[0].per_instance.ad_all[0] == 0.0


def test_the_reports_first_line_says_which_convention_and_that_the_folders_name_chose_it(test_set, tmp_path):
    from cornet.eval.report import write_report

    estimates = _half_turn_estimates(test_set, 26)
    unknown = score_estimates(test_set, estimates, [(0, 26)], min_visib=0.0)  # a folder called tless_like
    first = write_report(tmp_path / "a", unknown, [(0, 26)], "t").splitlines()[2]
    assert first.startswith("AD{D|I}: ADI for objects with symmetries")
    assert "'tless_like' is not a dataset the BOP toolkit lists" in first and "--dataset-name (e.g. tless)" in first
    named = score_estimates(test_set, estimates, [(0, 26)], min_visib=0.0, dataset_name="tless")
    first = write_report(tmp_path / "b", named, [(0, 26)], "t").splitlines()[2]
    assert first.startswith("AD{D|I}: ADI for every object") and "named 'tless' with --dataset-name" in first


def test_symmetric_convention_choices_and_bad_values():
    tless = ad_convention(None, "tless", lambda obj_id: False)
    assert tless.name == "bop" and all(tless.is_symmetric(i) for i in range(1, 31))
    lmo = ad_convention(None, "lmo", lambda obj_id: False)
    assert [i for i in range(1, 16) if lmo.is_symmetric(i)] == [10, 11]
    assert ad_convention(None, None, lambda obj_id: obj_id == 3).name == "auto"
    with pytest.raises(InputError, match="not a dataset the BOP toolkit lists"):
        ad_convention("bop", None, lambda obj_id: False)
    with pytest.raises(InputError, match="--symmetric must be"):
        ad_convention("7,x", "tless", lambda obj_id: False)


@pytest.fixture(scope="module")
def two_instance_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval2") / "pairs"
    settings = SceneSettings(
        objects=(29,), instances=(2, 2), primitives=(0, 0), occlusion="none", label_corners=False,
    )  # fmt: skip
    job = SynthJob(settings, images=3, seed=11, images_per_scene=3, split="test_primesense")
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    return BopDataset(out, "test_primesense")


def test_per_image_and_per_instance_counts_differ_with_two_instances(two_instance_set):
    dataset = two_instance_set
    # One exact estimate per image, of its first instance: every image right, half the instances.
    estimates = [
        Estimate(0, r.im_id, 29, 0.9, next(g for g in r.gts if g.obj_id == 29).pose, 0.1) for r in dataset.images(0)
    ]
    scores = score_estimates(dataset, estimates, [(0, 29)], min_visib=0.0)
    (row,) = target_rows(scores, [(0, 29)])
    assert (row.images, row.instances) == (3, 6)
    assert row.per_image.ad_detected[0] == 100.0 and row.per_image.detection == 100.0
    assert row.per_instance.ad_all[0] == 50.0 and row.per_instance.detection == 50.0


def test_targets_the_dataset_lacks_are_skipped_and_named(test_set):
    scores = score_estimates(test_set, [], [(0, 26), (5, 26), (0, 99), (0, 19)], min_visib=0.0)
    assert len(scores.skipped) == 2
    assert "no scene 5" in scores.skipped[0] and "no model of object 99" in scores.skipped[1]
    assert {r.obj_id for r in scores.instances} == {26, 19}


def test_points_are_the_evaluation_models_vertices_and_models_eval_is_preferred(test_set, tmp_path):
    copy = tmp_path / "with_eval"
    shutil.copytree(test_set.root, copy)
    dataset = BopDataset(copy, "test_primesense")
    assert dataset.eval_models_dir == dataset.models_dir
    assert len(evaluation_points(dataset, 26, "vertices", 0)) == len(read_vertices(dataset.model_path(26)))
    assert len(evaluation_points(dataset, 26, "sampled", 500)) == 500
    (copy / "models_eval").mkdir()
    box = box_mesh((60, 40, 20))
    trimesh.Trimesh(box.vertices, box.faces).export(copy / "models_eval" / "obj_000026.ply")
    dataset = BopDataset(copy, "test_primesense")
    assert dataset.eval_models_dir.name == "models_eval"
    assert len(evaluation_points(dataset, 26, "vertices", 0)) == 8  # the box's corners


def _detections(count: int = 40):
    from cornet.detector.infer import Detections

    rng = np.random.default_rng(3)
    return Detections(rng.uniform(0, 500, (count, 4)), np.linspace(1.0, 0.5, count), rng.uniform(0, 500, (count, 7, 2)))


def test_detection_jitter_is_fixed_per_image_and_seed_and_moves_the_points_alone():
    from cornet.eval.run import DetectionJitter

    detections = _detections()
    jitter = DetectionJitter(0.01, seed=1)
    moved = jitter.apply(detections, scene_id=2, im_id=5)
    assert np.array_equal(moved.points, jitter.apply(detections, 2, 5).points)  # a resumed run draws the same
    assert not np.array_equal(moved.points, jitter.apply(detections, 2, 6).points)
    assert not np.array_equal(moved.points, DetectionJitter(0.01, seed=2).apply(detections, 2, 5).points)
    offsets = moved.points - detections.points
    assert 0.008 < offsets.std() < 0.012 and np.abs(offsets).max() < 0.06
    assert np.array_equal(moved.boxes, detections.boxes) and np.array_equal(moved.scores, detections.scores)


def test_a_run_resumed_with_another_jitter_is_refused(tmp_path):
    import json

    from cornet.eval.run import DetectionJitter, read_progress

    log = tmp_path / "estimates.jsonl"
    entry = {"scene_id": 2, "im_id": 5, "estimates": [], "jitter": DetectionJitter(0.01, 1).to_json()}
    log.write_text(json.dumps(entry) + "\n" + '{"scene_id": 2, "im_')  # and the line a stopped run was writing
    assert list(read_progress(log, DetectionJitter(0.01, 1))) == [(2, 5)]
    for other in (None, DetectionJitter(0.01, 2), DetectionJitter(0.02, 1)):
        with pytest.raises(InputError, match=r"estimates\.jsonl: written with detection jitter"):
            read_progress(log, other)
    plain = tmp_path / "plain.jsonl"
    plain.write_text(json.dumps({"scene_id": 3, "im_id": 0, "estimates": []}) + "\n")  # written before the option
    assert list(read_progress(plain)) == [(3, 0)]
    with pytest.raises(InputError, match="this run has"):
        read_progress(plain, DetectionJitter(0.01, 1))


def test_a_run_resumed_with_the_mirrored_search_told_otherwise_is_refused(tmp_path):
    import json

    from cornet.eval.run import read_progress

    log = tmp_path / "estimates.jsonl"
    log.write_text(json.dumps({"scene_id": 2, "im_id": 5, "estimates": [], "mirrored_search": True}) + "\n")
    assert list(read_progress(log, mirrored_search=True)) == [(2, 5)]
    with pytest.raises(InputError, match=r"estimates\.jsonl: written with mirrored_search True, this run has False"):
        read_progress(log)
    plain = tmp_path / "plain.jsonl"
    plain.write_text(json.dumps({"scene_id": 3, "im_id": 0, "estimates": []}) + "\n")  # written before the option
    assert list(read_progress(plain)) == [(3, 0)]
    with pytest.raises(InputError, match=r"mirrored_search False, this run has True.*--no-mirrored-search to continue"):
        read_progress(plain, mirrored_search=True)


def test_a_run_resumed_with_stop_when_clear_told_otherwise_is_refused(tmp_path):
    import json

    from cornet.eval.run import read_progress

    log = tmp_path / "estimates.jsonl"
    log.write_text(json.dumps({"scene_id": 2, "im_id": 5, "estimates": [], "stop_when_clear": True}) + "\n")
    assert list(read_progress(log, stop_when_clear=True)) == [(2, 5)]
    with pytest.raises(InputError, match=r"stop_when_clear True, this run has False.*--stop-when-clear to"):
        read_progress(log)
    plain = tmp_path / "plain.jsonl"
    plain.write_text(json.dumps({"scene_id": 3, "im_id": 0, "estimates": []}) + "\n")  # every search ran then
    with pytest.raises(InputError, match=r"stop_when_clear False, this run has True.*--no-stop-when-clear to continue"):
        read_progress(plain, stop_when_clear=True)


def test_an_evaluation_with_depth_says_so_refuses_to_mix_with_one_without_and_needs_the_depth_images(
    test_set, tmp_path
):
    import shutil

    from cornet.data.bop import BopDataset
    from cornet.eval.run import image_tasks, run_evaluation

    tasks = image_tasks(test_set, [(0, 26)], None)[:1]
    (entry,) = run_evaluation(test_set, tasks, tmp_path / "rgbd", workers=1, progress=False, mirrored_search=False,
                              depth=True)  # fmt: skip
    assert entry["depth"] is True and entry["estimates"]
    with pytest.raises(InputError, match=r"estimates\.jsonl: written with depth, this run has none.*--depth"):
        run_evaluation(test_set, tasks, tmp_path / "rgbd", workers=1, progress=False, mirrored_search=False)
    colour_only = tmp_path / "colour_only"
    shutil.copytree(test_set.root, colour_only)
    for folder in colour_only.glob(f"{test_set.split}/*/depth"):
        shutil.rmtree(folder)
    without = BopDataset(colour_only, test_set.split)
    with pytest.raises(InputError, match=r"--depth: 1 of the 1 images have no depth image .*leave --depth out"):
        run_evaluation(without, tasks, tmp_path / "none", workers=1, progress=False, mirrored_search=False, depth=True)


def test_an_evaluation_in_two_processes_records_each_image_once_and_resumes_without_redoing_any(test_set, tmp_path):
    from cornet.eval.run import estimates_of, image_tasks, run_evaluation

    tasks = image_tasks(test_set, [(0, 26)], None)
    assert [(t.scene_id, t.im_id, t.obj_ids) for t in tasks] == [(0, i, (26,)) for i in range(4)]
    first = run_evaluation(test_set, tasks[:2], tmp_path, workers=2, progress=False, mirrored_search=False)
    log = tmp_path / "estimates.jsonl"
    written = log.read_text().splitlines()
    assert len(written) == 2 and sorted(e["im_id"] for e in first) == [0, 1]
    entries = run_evaluation(test_set, tasks, tmp_path, workers=2, progress=False, mirrored_search=False)
    lines = log.read_text().splitlines()
    assert len(lines) == 4 and lines[:2] == written  # the finished images are not searched again
    assert [e["im_id"] for e in entries] == [0, 1, 2, 3]  # in the tasks' order, whichever worker finished first
    for entry in entries:
        assert entry["mirrored_search"] is False and entry["detections"] > 0 and entry["pose_seconds"].keys() == {"26"}
        assert entry["stop_when_clear"] is True and 1 <= entry["searches"]["26"] <= 2  # the default; no mirrored
        assert entry["estimates"] and {e["obj_id"] for e in entry["estimates"]} == {26}
    estimates = estimates_of(entries)
    assert all(np.allclose(e.pose.R @ e.pose.R.T, np.eye(3), atol=1e-6) for e in estimates)
    scores = score_estimates(test_set, estimates, [(0, 26)], min_visib=0.0)
    assert len(scores.instances) == 4 and sum(r.found for r in scores.instances) >= 3  # all four when written


def test_a_run_resumed_with_other_detection_scales_is_refused(tmp_path):
    import json

    from cornet.eval.run import read_progress

    log = tmp_path / "estimates.jsonl"
    log.write_text(json.dumps({"scene_id": 2, "im_id": 5, "estimates": [], "scales": [1.0, 0.5]}) + "\n")
    assert list(read_progress(log, scales=(1.0, 0.5))) == [(2, 5)]
    with pytest.raises(InputError, match=r"written with detection scales 1,0\.5, this run has 1;.*--scales 1,0\.5"):
        read_progress(log)
    plain = tmp_path / "plain.jsonl"
    plain.write_text(json.dumps({"scene_id": 3, "im_id": 0, "estimates": []}) + "\n")  # written before the option
    assert list(read_progress(plain)) == [(3, 0)]
