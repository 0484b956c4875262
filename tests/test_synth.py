"""Synthetic data: corner labels, canonical ordering, resume, determinism, BOP round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cornet.assets import TLESS_MODELS
from cornet.corners import PERMUTATIONS, Corners, extract_corners
from cornet.data.bop import BopDataset
from cornet.geometry import Camera, Pose, look_at, project
from cornet.io import InputError
from cornet.mesh import box_mesh
from cornet.render import RenderObject, get_renderer
from cornet.synth.dataset import SceneMaker, SynthJob, synthesize
from cornet.synth.labels import apply_canonical, label_corners
from cornet.synth.scene import SceneSettings

SETTINGS = SceneSettings(objects=(19, 25), instances=(2, 3), primitives=(0, 1))
CAMERA = Camera(np.array([[1075.0, 0, 360], [0, 1074.0, 270], [0, 0, 1]]), 720, 540)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    job = SynthJob(SETTINGS, images=6, seed=3, images_per_scene=2)
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    return out, job


def test_stored_labels_are_the_projections_of_the_ground_truth_poses_with_their_convex_edges(
    small_dataset, tless_models
):
    out, job = small_dataset
    dataset = BopDataset(out, split=job.split)
    corners_of = {obj_id: extract_corners(model) for obj_id, model in tless_models.items()}
    checked, convexities = 0, set()
    for scene_id in dataset.scene_ids:
        labels = json.loads((dataset.scene_dir(scene_id) / "scene_corners.json").read_text())
        for record in dataset.images(scene_id):
            for corner in labels["images"][str(record.im_id)]:
                gt = record.gts[corner["gt_index"]]
                assert gt.obj_id == corner["obj_id"]
                points_3d = corners_of[gt.obj_id].control_points(job.settings.spacing)[corner["corner_id"]]
                expected = project(points_3d[PERMUTATIONS[corner["sigma"]]], gt.pose, record.camera)
                stored = np.reshape(corner["keypoints"], (7, 3))[:, :2]
                # Stored poses and points carry a few decimals: agreement to 0.05 px.
                assert np.abs(stored - expected).max() < 0.05
                assert corner["convex_edges"] == corners_of[gt.obj_id].edge_convex[corner["corner_id"]].sum()
                convexities.add(corner["convex_edges"])
                checked += 1
    assert checked > 20
    assert {0, 3} <= convexities  # inner and outer corners both labelled


def test_dataset_reads_back_with_identical_poses(small_dataset):
    out, job = small_dataset
    maker = SceneMaker(job, TLESS_MODELS)
    dataset = BopDataset(out, split=job.split)
    assert dataset.scene_ids == [0, 1, 2]
    for scene_id in dataset.scene_ids:
        for record in dataset.images(scene_id):
            image = maker.make(scene_id, record.im_id)
            expected = [image.spec.objects[k] for k in image.gt_objects]
            assert [g.obj_id for g in record.gts] == [o.obj_id for o in expected]
            for gt, placed in zip(record.gts, expected, strict=True):
                assert np.allclose(gt.pose.R, placed.pose.R, atol=1e-9)
                assert np.allclose(gt.pose.t, placed.pose.t, atol=1e-9)
            assert np.allclose(record.camera.K, image.spec.camera.K)
            assert record.rgb().shape == (540, 720, 3)
            depth = record.depth()
            assert np.abs(depth - image.depth).max() <= 0.05 + 1e-4  # depth_scale 0.1 mm
            assert np.array_equal(record.mask_visib(0), image.masks_visib[0])


def test_resume_gives_the_dataset_of_an_uninterrupted_run(small_dataset, tmp_path):
    out, job = small_dataset
    resumed = tmp_path / "resumed"
    synthesize(resumed, job, TLESS_MODELS, workers=1, progress=False)
    # Stop in the middle of scene 1: its JSON files are gone, an image is half written.
    scene = resumed / job.split / "000001"
    for name in ("scene_gt.json", "scene_corners.json", "scene_gt_info.json"):
        (scene / name).unlink()
    (scene / "rgb" / "000001.jpg").write_bytes(b"half")
    assert synthesize(resumed, job, TLESS_MODELS, workers=1, progress=False) == 2  # only scene 1 again
    assert _files(resumed) == _files(out)


def test_two_workers_write_the_same_bytes(small_dataset, tmp_path):
    out, job = small_dataset
    synthesize(tmp_path / "parallel", job, TLESS_MODELS, workers=2, progress=False)
    assert _files(tmp_path / "parallel") == _files(out)


def test_resuming_with_other_settings_is_refused(small_dataset):
    out, _ = small_dataset
    other = SynthJob(SETTINGS, images=6, seed=4, images_per_scene=2)
    with pytest.raises(InputError, match="other settings"):
        synthesize(out, other, TLESS_MODELS, workers=1, progress=False)


def test_unknown_object_or_models_folder_without_the_file_is_refused(tmp_path):
    job = SynthJob(SceneSettings(objects=(19, 31)), images=2)
    with pytest.raises(InputError, match="no model file for object 31"):
        synthesize(tmp_path / "x", job, TLESS_MODELS, workers=1, progress=False)
    with pytest.raises(InputError, match="no such models folder"):
        synthesize(tmp_path / "y", job, tmp_path / "missing", workers=1, progress=False)


def _render_boxes(objects):
    return get_renderer().render(objects, CAMERA, silhouettes=True)


def test_occluded_corner_is_not_a_positive():
    box = box_mesh((80, 60, 40))
    corners = extract_corners(box)
    pose = look_at(np.array([300.0, -350.0, 300.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    apex_cam = pose.apply(corners.apex)
    nearest = int(np.argmin(apex_cam[:, 2]))  # the corner facing the camera
    # A small plate 100 mm in front of that corner, on the line of sight.
    plate = box_mesh((15, 15, 2))
    ray = apex_cam[nearest] / np.linalg.norm(apex_cam[nearest])
    plate_pose = Pose(np.eye(3), apex_cam[nearest] - 100 * ray)

    def labels_in(rendering):
        return label_corners(
            corners, 15.0, pose, CAMERA, rendering.depth, rendering.instance, 0, rendering.silhouettes[0], 3.0
        )

    labels = labels_in(_render_boxes([RenderObject(box, pose)]))
    assert labels.positive[nearest]
    labels_covered = labels_in(_render_boxes([RenderObject(box, pose), RenderObject(plate, plate_pose)]))
    assert labels_covered.occluded[nearest] and not labels_covered.positive[nearest]
    others = np.arange(len(corners)) != nearest
    assert np.array_equal(labels_covered.positive[others], labels.positive[others])
    # Corners on the far side of the box face away and are never positive.
    assert not labels.positive[apex_cam[:, 2] > np.median(apex_cam[:, 2]) + 20].any()


def test_canonical_label_is_invariant_to_relabelling_the_3d_corner(tless_models):
    model = tless_models[25]
    corners = extract_corners(model)
    pose = look_at(np.array([250.0, -400.0, 350.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    reference = project(corners.control_points(20.0), pose, CAMERA)
    for sigma in PERMUTATIONS[1:]:
        rolled_axes = corners.axes[:, [int(sigma[1]) - 1, int(sigma[2]) - 1, int(sigma[3]) - 1]]
        rolled = Corners(
            corners.apex,
            rolled_axes,
            corners.convex,
            corners.edge_convex,
            corners.edge_length,
            corners.outward,
        )
        relabelled = project(rolled.control_points(20.0), pose, CAMERA)
        assert not np.allclose(relabelled, reference)
        assert np.allclose(apply_canonical(relabelled)[0], apply_canonical(reference)[0])


def test_canonical_first_axis_points_up_most():
    points = np.zeros((1, 7, 2))
    points[0, 1:4] = [[10, 0], [0, -10], [-5, 5]]  # a2 points up (towards -y)
    labelled, sigma = apply_canonical(points)
    assert sigma[0] == 1 and np.allclose(labelled[0, 1], [0, -10])


def _rests_on_its_support(settings: SceneSettings, seed: int, models: dict) -> list[bool]:
    """For each part of a sampled scene: whether its centre of mass lies above the polygon of
    its points touching the table (z = 0), as a part at rest has it."""
    import trimesh
    from scipy.spatial import Delaunay, QhullError

    from cornet.synth.scene import sample_scene

    spec = sample_scene(np.random.default_rng(seed), settings, models, [])
    to_world = spec.world_to_camera.inverse()
    resting = []
    for placed in spec.objects:
        pose = to_world.compose(placed.pose)
        mesh = trimesh.Trimesh(placed.model.vertices, placed.model.faces)
        hull = pose.apply(mesh.convex_hull.vertices)
        assert hull[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # on the table, not in it
        support = hull[hull[:, 2] < 0.5, :2]
        centre = pose.apply(mesh.center_mass[None])[0, :2]
        try:
            resting.append(bool(Delaunay(support).find_simplex(centre) >= 0))
        except (QhullError, ValueError):  # a vertex or an edge on the table: no polygon
            resting.append(False)
    return resting


def test_stable_resting_puts_each_part_on_a_face_under_its_centre_of_mass():
    stable = SceneSettings(objects=(7, 19, 25), instances=(4, 4), primitives=(0, 0), resting="stable")
    models = SceneMaker(SynthJob(stable, images=1), TLESS_MODELS).models
    assert all(r for seed in range(3) for r in _rests_on_its_support(stable, seed, models))
    anyhow = SceneSettings(objects=(7, 19, 25), instances=(4, 4), primitives=(0, 0), float_probability=0.0)
    assert np.mean([r for seed in range(3) for r in _rests_on_its_support(anyhow, seed, models)]) < 0.5
    with pytest.raises(ValueError, match="resting must be one of any, stable"):
        SceneSettings(resting="upright")


def test_the_structured_light_depth_changes_the_depth_written_and_nothing_else():
    perfect = SceneSettings(objects=(26,), instances=(2, 2), primitives=(0, 1))
    camera_like = SceneSettings(objects=(26,), instances=(2, 2), primitives=(0, 1), depth_sensor="structured-light")
    a = SceneMaker(SynthJob(perfect, images=1, seed=3), TLESS_MODELS).make(0, 0)
    b = SceneMaker(SynthJob(camera_like, images=1, seed=3), TLESS_MODELS).make(0, 0)
    again = SceneMaker(SynthJob(camera_like, images=1, seed=3), TLESS_MODELS).make(0, 0)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.masks_visib, b.masks_visib)
    assert [c.points.tolist() for c in a.labels] == [c.points.tolist() for c in b.labels]  # labels see the truth
    assert np.array_equal(b.depth, again.depth)  # its own seeded draws
    holes = (a.depth > 0) & (b.depth == 0)
    assert 0.005 < holes.mean() < 0.2
    both = (a.depth > 0) & (b.depth > 0)
    assert 0.5 < np.std(b.depth[both] - a.depth[both]) < 10.0
    with pytest.raises(ValueError, match="depth_sensor must be one of perfect, structured-light"):
        SceneSettings(depth_sensor="lidar")
