"""Procedurally generated training parts: solids with corners, the same for an index, labelled
in datasets from the models the dataset stores."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from cornet.assets import TLESS_MODELS
from cornet.corners import PERMUTATIONS, extract_corners
from cornet.data.bop import BopDataset
from cornet.geometry import project
from cornet.io import InputError
from cornet.mesh import load_mesh
from cornet.synth.dataset import SynthJob, synthesize
from cornet.synth.moulded_parts import moulded_part
from cornet.synth.random_parts import is_random_part, random_part, random_part_id, random_parts
from cornet.synth.scene import SceneSettings


@pytest.mark.parametrize("make_part", [random_part, moulded_part], ids=["machined", "moulded"])
def test_a_random_part_is_a_function_of_its_index(make_part):
    again = make_part(3)
    np.testing.assert_array_equal(make_part(3).vertices, again.vertices)
    assert make_part(4).vertices.shape != again.vertices.shape or not np.allclose(
        make_part(4).vertices, again.vertices
    )
    with pytest.raises(ValueError, match="index"):
        make_part(-1)


def test_random_parts_are_closed_solids_with_convex_and_concave_corners():
    convex = concave = 0
    for index in range(8):
        part = random_part(index)
        assert part.trimesh.is_watertight, index
        assert 40.0 <= part.diameter <= 200.0, (index, part.diameter)
        corners = extract_corners(part)
        assert len(corners) >= 4, index
        convex += int(corners.convex.sum())
        concave += int((~corners.convex).sum())
    assert convex >= 30 and concave >= 10, (convex, concave)


def test_random_part_share_outside_zero_to_one_is_refused():
    with pytest.raises(ValueError, match="random_part_share"):
        SceneSettings(random_parts=4, random_part_share=1.5)


@pytest.mark.parametrize("family", ["machined", "moulded"])
def test_dataset_labels_random_parts_by_the_models_it_stores(tmp_path, family):
    settings = SceneSettings(
        objects=(25,), instances=(3, 4), primitives=(0, 0), random_parts=3, random_part_share=0.7,
        random_part_family=family,
    )  # fmt: skip
    job = SynthJob(settings, images=2, seed=5, images_per_scene=2)
    out = tmp_path / "data"
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    dataset = BopDataset(out, split=job.split)
    stored = {k: load_mesh(out / "models" / f"obj_{random_part_id(k):06d}.ply") for k in range(3)}
    for k, model in random_parts(3, family).items():  # the family asked for, not another
        assert stored[k - random_part_id(0)].diameter == pytest.approx(model.diameter, rel=1e-4)
    corners_of = {random_part_id(k): extract_corners(model) for k, model in stored.items()}
    checked = 0
    for scene_id in dataset.scene_ids:
        labels = json.loads((dataset.scene_dir(scene_id) / "scene_corners.json").read_text())
        for record in dataset.images(scene_id):
            for corner in labels["images"][str(record.im_id)]:
                if not is_random_part(corner["obj_id"]):
                    continue
                gt = record.gts[corner["gt_index"]]
                points_3d = corners_of[gt.obj_id].control_points(settings.spacing)[corner["corner_id"]]
                expected = project(points_3d[PERMUTATIONS[corner["sigma"]]], gt.pose, record.camera)
                assert np.abs(np.reshape(corner["keypoints"], (7, 3))[:, :2] - expected).max() < 0.05
                checked += corner["positive"]
    assert checked >= 5


def test_a_dataset_written_before_random_parts_existed_resumes_and_refuses_them(tmp_path):
    job = SynthJob(SceneSettings(objects=(25,), instances=(1, 1), primitives=(0, 0)), images=1, seed=2)
    out = tmp_path / "data"
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    config = json.loads((out / "synth_config.json").read_text())
    for key in ("random_parts", "random_part_share", "random_part_family"):
        del config["settings"][key]
    (out / "synth_config.json").write_text(json.dumps(config))
    assert synthesize(out, job, TLESS_MODELS, workers=1, progress=False) == 0
    with_parts = SynthJob(dataclasses.replace(job.settings, random_parts=2), images=1, seed=2)
    with pytest.raises(InputError, match="other settings"):
        synthesize(out, with_parts, TLESS_MODELS, workers=1, progress=False)


def test_synth_command_refuses_a_share_outside_zero_to_one(tmp_path, capsys):
    from cornet.cli import main

    arguments = ["synth", "--out", str(tmp_path / "d"), "--images", "1", "--random-parts", "3"]
    assert main([*arguments, "--random-part-share", "2"]) == 2
    assert "--random-part-share" in capsys.readouterr().err
    assert main([*arguments, "--random-part-family", "cast"]) == 2
    assert "--random-part-family" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
