"""End to end: the demo, and the shipped detector finding an unseen object."""

from __future__ import annotations

import json
import warnings

from cornet.assets import TLESS_MODELS
from cornet.demo import run_demo
from cornet.detector.infer import Detector
from cornet.eval.metrics import add_symmetric
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.protocol import single_object_settings


def test_demo_runs_end_to_end_on_a_small_image(tmp_path, capsys):
    reports = run_demo(tmp_path, image_scale=0.5)
    assert [r.obj_id for r in reports] == [7, 8, 20, 26, 29]
    for name in ("scene.png", "overlay.png", "poses.json"):
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "poses.json").read_text())
    assert data["camera"]["width"] == 360 and set(data["seconds"]) == {"scene", "detection", "poses"}
    out = capsys.readouterr().out
    assert "new objects correct (within 10% of their diameter)" in out
    # "correct" is said only of poses under 10% of the diameter, with the error beside it.
    for report in reports:
        assert report.correct == (report.error < 0.1 * report.diameter)
        verdict = "yes" if report.correct else "no"
        assert any(line.startswith(f"| {report.obj_id} | {verdict}") and f"{report.error:.1f}" in line
                   for line in out.splitlines())  # fmt: skip


def test_shipped_detector_and_pose_search_find_unseen_objects_alone_in_clean_scenes():
    # The first six scenes of bench/single_object.py of T-LESS 20 and 26 (7 and 8, with 83 and
    # 144 corners, are the slowest to search). When this test was written (four of 24
    # scenes found then, its bound 3) the detector's rough control points left the pipeline
    # few; the search has since learnt to live with them and found 11 of these 12 on
    # 2026-12-22 (bench/single_object.py: 84% of its 240 scenes).
    detector = Detector()
    found = []
    for obj_id in (20, 26):
        symmetries = None
        for seed in range(6):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MeshWarning)
                maker = SceneMaker(SynthJob(single_object_settings(obj_id), images=1, seed=seed), TLESS_MODELS)
            scene = maker.make(0, 0)
            model, truth = maker.models[obj_id], scene.spec.objects[0]
            result = run_image(scene.rgb, scene.spec.camera, [Target(obj_id, model, maker.corners[obj_id])], detector)
            poses = result.poses[obj_id]
            if not poses:
                continue
            if symmetries is None:  # the same model in every scene of this object
                points, symmetries = model.sample_points(1000, seed=0), find_symmetries(model).discrete
            best = poses[0].pose
            error = add_symmetric(best.R, best.t, truth.pose.R, truth.pose.t, points, symmetries)
            if error < 0.1 * model.diameter:
                found.append((obj_id, seed))
    assert len(found) >= 9, found
