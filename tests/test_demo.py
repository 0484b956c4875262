"""End to end: the demo, and the shipped detector finding an unseen object."""

from __future__ import annotations

import json
import warnings

import pytest

from cornet.assets import TLESS_MODELS
from cornet.demo import run_demo
from cornet.detector.infer import Detector
from cornet.eval.metrics import add_symmetric
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.scene import SceneSettings


def test_demo_runs_end_to_end_on_a_small_image(tmp_path, capsys):
    reports = run_demo(tmp_path, image_scale=0.5)
    assert [r.obj_id for r in reports] == [7, 8, 20, 26, 29]
    for name in ("scene.png", "overlay.png", "poses.json"):
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "poses.json").read_text())
    assert data["camera"]["width"] == 360 and set(data["seconds"]) == {"scene", "detection", "poses"}
    assert "new objects within 10% of their diameter" in capsys.readouterr().out


@pytest.mark.parametrize("obj_id, seed", [(26, 1), (29, 2), (8, 3)])
def test_shipped_detector_and_pose_search_find_an_unseen_object(obj_id, seed):
    settings = SceneSettings(
        objects=(obj_id,), instances=(1, 1), primitives=(0, 0), occlusion="none",
        distance_mm=(600.0, 700.0), elevation_deg=(35.0, 55.0), label_corners=False,
    )  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshWarning)
        maker = SceneMaker(SynthJob(settings, images=1, seed=seed), TLESS_MODELS)
    scene = maker.make(0, 0)
    model, truth = maker.models[obj_id], scene.spec.objects[0]
    result = run_image(scene.rgb, scene.spec.camera, [Target(obj_id, model, maker.corners[obj_id])], Detector())
    poses = result.poses[obj_id]
    assert poses, f"object {obj_id} not found ({len(result.detections)} corners detected)"
    points = model.sample_points(2000, seed=0)
    error = add_symmetric(
        poses[0].pose.R, poses[0].pose.t, truth.pose.R, truth.pose.t, points, find_symmetries(model).discrete
    )
    assert error < 0.1 * model.diameter
