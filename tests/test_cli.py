"""The command line: help for every command, outputs, and clear errors on bad input."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import trimesh

from cornet.assets import TLESS_MODELS, tless_model_path
from cornet.cli import build_parser, main
from cornet.errors import CornetError
from cornet.io import write_image

COMMANDS = ["corners", "info", "synth", "train", "detect", "estimate", "eval", "demo"]


def test_every_command_has_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert all(command in text for command in COMMANDS)
    for command in COMMANDS:
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "usage: cornet " + command in capsys.readouterr().out


def test_corners_command_writes_json_and_picture(tmp_path, capsys):
    out, picture = tmp_path / "c.json", tmp_path / "c.png"
    assert main(["corners", str(tless_model_path(19)), "--out", str(out), "--image", str(picture)]) == 0
    data = json.loads(out.read_text())
    assert data["format"] == "cornet-corners/1" and len(data["corners"]) > 8
    assert picture.stat().st_size > 10000
    assert "corners" in capsys.readouterr().out


def test_info_command_writes_models_info(tmp_path):
    out = tmp_path / "models_info.json"
    assert main(["info", str(tless_model_path(19)), "--out", str(out)]) == 0
    entry = json.loads(out.read_text())["19"]
    assert entry["diameter"] == pytest.approx(89.07, abs=0.05) and len(entry["symmetries_discrete"]) == 1


def test_bad_inputs_give_an_error_message_and_status_2(tmp_path, capsys):
    assert main(["corners", str(tmp_path / "missing.ply")]) == 2
    assert "missing.ply: no such file" in capsys.readouterr().err
    metres = tmp_path / "part.stl"
    trimesh.creation.box(extents=(0.05, 0.04, 0.03)).export(metres)
    assert main(["corners", str(metres)]) == 2
    assert "--scale 1000" in capsys.readouterr().err
    image = tmp_path / "image.png"
    write_image(image, np.zeros((240, 320, 3), np.uint8))
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"cam_K": [500, 0, 700, 0, 500, 120, 0, 0, 1]}))
    code = main(["estimate", "--model", str(tless_model_path(26)), "--image", str(image), "--camera", str(camera)])
    assert code == 2 and "do not fit this image" in capsys.readouterr().err
    camera.write_text("{not json")
    code = main(["estimate", "--model", str(tless_model_path(26)), "--image", str(image), "--camera", str(camera)])
    assert code == 2 and "not valid JSON" in capsys.readouterr().err
    assert main(["eval", "--dataset", str(tmp_path / "nothing")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["train", "--eval-only"]) == 2
    assert "--val" in capsys.readouterr().err


def test_parser_knows_the_synth_options():
    args = build_parser().parse_args(["synth", "--out", "x", "--objects", "7,8", "--instances", "2,4"])
    assert args.objects == (7, 8) and args.instances == (2, 4)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["synth", "--out", "x", "--objects", "7,a"])


def test_estimate_command_with_given_detections_writes_poses_and_overlay(tmp_path, tless_models):
    from cornet.corners import PERMUTATIONS, extract_corners
    from cornet.geometry import Camera, Pose, axis_angle_to_matrix, project
    from cornet.render import RenderObject, get_renderer

    model = tless_models[26]
    corners = extract_corners(model)
    K = np.array([[1075.65, 0, 360], [0, 1073.9, 270], [0, 0, 1]])
    camera = Camera(K, 720, 540)
    pose = Pose(axis_angle_to_matrix([1.0, -0.6, 0.3], 2.2), np.array([10.0, -5.0, 700.0]))
    write_image(tmp_path / "image.png", get_renderer().render([RenderObject(model, pose)], camera).rgb)
    (tmp_path / "camera.json").write_text(json.dumps({"cam_K": K.ravel().tolist()}))
    apex_cam = pose.apply(corners.apex)
    facing = np.flatnonzero(np.sum((corners.outward @ pose.R.T) * -apex_cam, axis=1) > 0)
    points = project(corners.control_points(20.0)[facing], pose, camera)
    detections = {
        "spacing": 20.0,
        "detections": [
            {"box": [0, 0, 1, 1], "score": 0.9, "control_points": p[PERMUTATIONS[k % 3]].tolist()}
            for k, p in enumerate(points)
        ],
    }
    (tmp_path / "detections.json").write_text(json.dumps(detections))
    args = ["estimate", "--model", str(tless_model_path(26)), "--image", str(tmp_path / "image.png"),
            "--camera", str(tmp_path / "camera.json"), "--detections", str(tmp_path / "detections.json"),
            "--out", str(tmp_path / "poses.json"), "--overlay", str(tmp_path / "overlay.png")]  # fmt: skip
    assert main(args) == 0
    written = json.loads((tmp_path / "poses.json").read_text())
    best = written["poses"][0]
    assert np.allclose(best["t"], pose.t, atol=3.0)
    assert np.abs(np.array(best["R"]).reshape(3, 3) - pose.R).max() < 0.02
    assert (tmp_path / "overlay.png").stat().st_size > 10000
    assert "depth_agreement" not in best
    assert written["search"] == {"searches": 1, "stopped": "clear"}  # exact corners: the cheap search is clear


def test_estimate_with_a_depth_image_aligns_the_pose_to_it_and_refuses_bad_depth(tmp_path, tless_models, capsys):
    import cv2

    from cornet.corners import PERMUTATIONS, extract_corners
    from cornet.geometry import Camera, Pose, axis_angle_to_matrix, project
    from cornet.render import RenderObject, TexturedPlane, get_renderer

    model = tless_models[26]
    corners = extract_corners(model)
    K = np.array([[1075.65, 0, 360], [0, 1073.9, 270], [0, 0, 1]])
    camera = Camera(K, 720, 540)
    pose = Pose(axis_angle_to_matrix([1.0, -0.6, 0.3], 2.2), np.array([10.0, -5.0, 700.0]))
    table = TexturedPlane(np.full((8, 8, 3), 150, np.uint8), Pose(np.eye(3), [0.0, 0.0, 900.0]))
    rendering = get_renderer().render([RenderObject(model, pose)], camera, plane=table)
    write_image(tmp_path / "image.png", rendering.rgb)
    noisy = rendering.depth + np.random.default_rng(0).normal(0, 1.0, rendering.depth.shape) * (rendering.depth > 0)
    cv2.imwrite(str(tmp_path / "depth.png"), np.round(noisy / 0.1).astype(np.uint16))  # BOP: 0.1 mm units
    (tmp_path / "camera.json").write_text(json.dumps({"cam_K": K.ravel().tolist(), "depth_scale": 0.1}))
    apex_cam = pose.apply(corners.apex)
    facing = np.flatnonzero(np.sum((corners.outward @ pose.R.T) * -apex_cam, axis=1) > 0)
    # Rough corners, their pose some millimetres off: the depth brings it home.
    points = project(corners.control_points(20.0)[facing], pose, camera)
    points += np.random.default_rng(1).normal(0, 2.0, points.shape)
    detections = {"spacing": 20.0, "detections": [
        {"box": [0, 0, 1, 1], "score": 0.9, "control_points": p[PERMUTATIONS[k % 3]].tolist()}
        for k, p in enumerate(points)
    ]}  # fmt: skip
    (tmp_path / "detections.json").write_text(json.dumps(detections))
    args = ["estimate", "--model", str(tless_model_path(26)), "--image", str(tmp_path / "image.png"),
            "--camera", str(tmp_path / "camera.json"), "--detections", str(tmp_path / "detections.json"),
            "--out", str(tmp_path / "poses.json"), "--max-poses", "3", "--fast"]  # fmt: skip
    assert main([*args, "--depth", str(tmp_path / "depth.png")]) == 0
    best = json.loads((tmp_path / "poses.json").read_text())["poses"][0]
    vertices = model.vertices
    found = Pose(np.array(best["R"]).reshape(3, 3), np.array(best["t"]))
    assert np.linalg.norm(found.apply(vertices) - pose.apply(vertices), axis=1).mean() < 1.0
    assert best["depth_agreement"] > 0.8
    # The camera file's depth scale (0.1 mm) read as 1 mm puts the part 7 m away: still in reach;
    # as 1000 mm, kilometres away: refused, naming the file.
    capsys.readouterr()
    assert main([*args, "--depth", str(tmp_path / "depth.png"), "--depth-scale", "1000"]) == 2
    assert "depth.png: its median depth with depth scale 1000.0" in capsys.readouterr().err
    assert main([*args, "--depth", str(tmp_path / "image.png")]) == 2
    assert "image.png: a depth image is one channel of 16-bit" in capsys.readouterr().err
    assert main([*args, "--depth-scale", "0.1"]) == 2
    assert "--depth-scale goes with --depth" in capsys.readouterr().err


def test_eval_command_scores_a_results_csv(tmp_path, capsys):
    from cornet.data.bop import BopDataset
    from cornet.eval.bop_results import Estimate, write_results
    from cornet.synth.dataset import SynthJob, synthesize
    from cornet.synth.scene import SceneSettings

    settings = SceneSettings(objects=(29,), instances=(1, 1), primitives=(0, 0), occlusion="none", label_corners=False)
    job = SynthJob(settings, images=2, seed=8, images_per_scene=2, split="test_primesense")
    synthesize(tmp_path / "data", job, TLESS_MODELS, workers=1, progress=False)
    dataset = BopDataset(tmp_path / "data", "test_primesense")
    estimates = [Estimate(0, r.im_id, 29, 1.0, r.gts[0].pose, 0.1) for r in dataset.images(0)]
    # Rows of a scene the dataset lacks, and of a target outside --targets, as in a whole-dataset CSV.
    elsewhere = [Estimate(7, 0, 29, 1.0, estimates[0].pose, 0.1), Estimate(0, 0, 19, 1.0, estimates[0].pose, 0.1)]
    write_results(tmp_path / "exact.csv", estimates + elsewhere)
    code = main(["eval", "--dataset", str(tmp_path / "data"), "--results", str(tmp_path / "exact.csv"),
                 "--out", str(tmp_path / "report"), "--overlays", "1", "--targets", "0:29,7:29"])  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    # per image: 2 images, all right and detected; per instance: 2 instances, the same.
    assert "| 00: 29 | 2 | 100.0 | 100.0 | 100.0 | 100.0 | 2 | 100.0 | 100.0 | 100.0 | 100.0 | 100.0 |" in out
    assert "1 of 4 rows" in out and "outside --targets" in out  # the object-19 row
    (skipped,) = [line for line in out.splitlines() if line.startswith("skipped")]
    assert "07: 29 (no scene 7" in skipped
    assert (tmp_path / "report" / "table.csv").exists() and any((tmp_path / "report" / "overlays").iterdir())


def test_eval_help_shows_percent_signs_once(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "10/20/30% of the diameter" in text and "%%" not in text


def _estimate_args(**options) -> argparse.Namespace:
    defaults = {"detections": "detections.json", "corner_noise": None, "max_poses": 5, "refine_top": None,
                "score_exponent": None, "fast": False, "image_overrules_corners_by": None,
                "mirrored_search": None, "stop_when_clear": None, "time_budget": None}  # fmt: skip
    return argparse.Namespace(**{**defaults, **options})


def test_the_corners_noise_of_estimate_comes_from_the_option_then_the_detections_file_then_the_default():
    from cornet.cli import estimate_settings
    from cornet.pose.image_refine import ImageRefineSettings

    told = {"spacing": 20.0, "corner_noise_px": [0.5, 0.6]}
    assert estimate_settings(_estimate_args(), told, None).image_refine.corner_noise_px == (0.5, 0.6)
    chosen = estimate_settings(_estimate_args(corner_noise=[1.0, 2.0]), told, None)
    assert chosen.image_refine.corner_noise_px == (1.0, 2.0)
    untold = estimate_settings(_estimate_args(), {"spacing": 20.0}, None)
    assert untold.image_refine.corner_noise_px == ImageRefineSettings().corner_noise_px
    assert chosen.max_results == 5 and chosen.spacing == 20.0


def test_estimate_refines_as_many_poses_against_the_image_as_told_and_refuses_a_negative_count():
    from cornet.cli import estimate_settings
    from cornet.pose import PoseSettings

    assert estimate_settings(_estimate_args(), {}, None).image_refine_top == PoseSettings().image_refine_top
    assert estimate_settings(_estimate_args(refine_top=3), {}, None).image_refine_top == 3
    with pytest.raises(CornetError, match=r"--refine-top.*-1"):
        estimate_settings(_estimate_args(refine_top=-1), {}, None)


def test_estimate_fast_takes_the_smaller_budgets_and_a_refine_top_beside_it_still_counts():
    from cornet.cli import estimate_settings
    from cornet.pose import PoseSettings

    fast = estimate_settings(_estimate_args(fast=True), {}, None)
    default = PoseSettings()
    assert (fast.max_refined, fast.max_scored, fast.image_refine_top) == (256, 32, 12)
    assert (default.max_refined, default.max_scored, default.image_refine_top) == (512, 256, 36)
    assert fast.spacing == default.spacing and fast.refine_schedule == default.refine_schedule
    assert estimate_settings(_estimate_args(fast=True, refine_top=3), {}, None).image_refine_top == 3


def test_estimate_weighs_the_detections_by_their_scores_only_when_told_and_refuses_a_negative_exponent():
    from cornet.cli import estimate_settings

    assert estimate_settings(_estimate_args(), {}, None).score_exponent == 0.0
    parsed = build_parser().parse_args(["estimate", "--model", "m.ply", "--image", "i.png", "--camera", "c.json",
                                        "--score-exponent", "1"])  # fmt: skip
    assert estimate_settings(parsed, {}, None).score_exponent == 1.0
    with pytest.raises(CornetError, match=r"--score-exponent.*-0.5"):
        estimate_settings(_estimate_args(score_exponent=-0.5), {}, None)


def test_estimate_searches_the_mirrored_orders_too_by_default_and_not_with_fast_unless_told():
    from cornet.cli import estimate_settings

    command = ["estimate", "--model", "m.ply", "--image", "i.png", "--camera", "c.json"]
    for flags, wanted in (([], True), (["--no-mirrored-search"], False), (["--fast"], False),
                          (["--fast", "--mirrored-search"], True)):  # fmt: skip
        settings = estimate_settings(build_parser().parse_args([*command, *flags]), {}, None)
        assert settings.mirrored_search is wanted, flags


def test_estimate_stops_when_clear_by_default_unless_told_and_refuses_a_time_budget_of_no_time():
    from cornet.cli import estimate_settings

    command = ["estimate", "--model", "m.ply", "--image", "i.png", "--camera", "c.json"]
    for flags, wanted in (([], True), (["--no-stop-when-clear"], False), (["--fast"], False)):
        settings = estimate_settings(build_parser().parse_args([*command, *flags]), {}, None)
        assert settings.stop_when_clear is wanted and settings.time_budget is None, flags
    assert estimate_settings(_estimate_args(time_budget=0.5), {}, None).time_budget == 0.5
    with pytest.raises(CornetError, match=r"--time-budget: .*more than 0, got 0"):
        estimate_settings(_estimate_args(time_budget=0.0), {}, None)


def test_estimate_lets_the_image_overrule_the_corners_by_the_margin_told_or_never_and_refuses_a_bad_margin():
    from cornet.cli import estimate_settings
    from cornet.pose.image_refine import ImageRefineSettings

    def margin(**options):
        return estimate_settings(_estimate_args(**options), {}, None).image_refine.image_overrules_corners_by

    assert margin() == ImageRefineSettings().image_overrules_corners_by == 0.2
    parsed = build_parser().parse_args(["estimate", "--model", "m.ply", "--image", "i.png", "--camera", "c.json",
                                        "--image-overrules-corners-by", "0.35"])  # fmt: skip
    assert estimate_settings(parsed, {}, None).image_refine.image_overrules_corners_by == 0.35
    assert margin(image_overrules_corners_by="None") is None
    for bad in ("-0.1", "much", "nan", "inf"):
        with pytest.raises(CornetError, match=r"--image-overrules-corners-by"):
            margin(image_overrules_corners_by=bad)


@pytest.mark.parametrize("noise", [[-1.0, 2.0], [1.0], "3.5 9.7", [1.0, float("inf")]])
def test_a_detections_file_whose_corner_noise_is_not_two_positive_numbers_is_refused_by_name(noise):
    from cornet.cli import estimate_settings

    with pytest.raises(CornetError, match=r"detections\.json: corner_noise_px"):
        estimate_settings(_estimate_args(), {"corner_noise_px": noise}, None)


def test_detect_estimate_and_eval_take_a_detection_pyramid_and_refuse_a_bad_one(tmp_path, capsys):
    estimate = ["estimate", "--model", "m.ply", "--image", "i.png", "--camera", "c.json"]
    assert build_parser().parse_args(estimate).scales == "1"  # the full image alone by default
    assert build_parser().parse_args([*estimate, "--scales", "1,0.5"]).scales == "1,0.5"
    assert build_parser().parse_args(["eval", "--dataset", "d", "--scales", "1,2"]).scales == "1,2"
    image = tmp_path / "image.png"
    write_image(image, np.zeros((240, 320, 3), np.uint8))
    assert main(["detect", str(image), "--scales", "1,zero", "--out", str(tmp_path / "d.json")]) == 2
    assert "--scales: a comma-separated list of numbers" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()
    assert main(["detect", str(image), "--scales", "1,0.5", "--out", str(tmp_path / "d.json")]) == 0
    assert (tmp_path / "d.json").exists()
