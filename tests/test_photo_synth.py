"""Photo-like training scenes (cornet synth --photo): print on the table, shadows, a camera model."""

from __future__ import annotations

import numpy as np
import pytest

from cornet.assets import TLESS_MODELS
from cornet.geometry import Camera, Pose, look_at
from cornet.mesh import box_mesh
from cornet.synth.dataset import SceneMaker, SynthJob, synthesize
from cornet.synth.scene import SceneSettings, photo_settings

CAMERA = Camera(np.array([[1075.0, 0, 360], [0, 1074.0, 270], [0, 0, 1]]), 720, 540)
PHOTO = photo_settings(SceneSettings(objects=(19, 25), instances=(2, 3), primitives=(0, 1)))


def test_print_lies_on_the_table_and_is_never_labelled():
    from cornet.synth.scene import render_scene, sample_scene

    maker = SceneMaker(SynthJob(PHOTO, images=1, seed=4), TLESS_MODELS)
    spec = sample_scene(np.random.default_rng([4, 0, 0]), PHOTO, maker.models, maker.primitives)
    assert 1 <= len(spec.decals) <= PHOTO.print_on_table
    with_print = render_scene(spec, maker.renderer)
    from dataclasses import replace

    without = render_scene(replace(spec, decals=()), maker.renderer)
    table = (without.instance < 0) & (without.depth > 0)
    changed = np.abs(with_print.rgb.astype(int) - without.rgb.astype(int)).sum(axis=2) > 30
    assert changed[table].mean() > 0.005  # print shows on the table
    assert not changed[without.instance >= 0].any()  # and nowhere on the parts, which stand on it
    assert np.array_equal(with_print.instance, without.instance)  # it is table, not an object
    image = maker.make(0, 0)
    assert len(image.labels) == len(image.gt_objects)  # labels of the parts alone


def test_a_point_light_casts_a_boxs_shadow_away_from_it_on_the_table():
    from cornet.render import Light, RenderObject, TexturedPlane, get_renderer
    from cornet.synth.shadows import cast_shadows, project_to_table

    # Half the light's height: a point lands twice as far from the light's foot.
    light = np.array([0.0, 0.0, 1000.0])
    assert np.allclose(project_to_table(np.array([[100.0, 0.0, 500.0]]), light), [[200.0, 0.0, 0.0]])
    world_to_camera = look_at(np.array([0.0, -700.0, 600.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    box = box_mesh((80, 80, 80))
    box_world = Pose(np.eye(3), np.array([0.0, 0.0, 40.0]))
    light_world = np.array([-600.0, 0.0, 600.0])  # low on the left: the shadow falls to the right
    plane = TexturedPlane(np.full((8, 8, 3), 200, np.uint8), world_to_camera, size=(3000, 3000))
    lights = [Light(tuple(world_to_camera.apply(light_world[None])[0]), intensity=0.8)]
    out = get_renderer().render([RenderObject(box, world_to_camera.compose(box_world))], CAMERA, lights, 0.2,
                                plane=plane)  # fmt: skip
    table = (out.instance < 0) & (out.depth > 0)
    shadowed = cast_shadows(out.rgb, table, [(box.vertices, box.faces, box_world)], [(light_world, 0.8)], 0.2,
                            world_to_camera, CAMERA, np.random.default_rng(0))  # fmt: skip
    darker = (out.rgb.astype(int) - shadowed.astype(int)).sum(axis=2) > 60
    assert not darker[out.instance >= 0].any()  # the box itself keeps its shading
    xs = np.nonzero(darker)[1]
    box_xs = np.nonzero(out.instance >= 0)[1]
    assert len(xs) > 500 and np.median(xs) > np.median(box_xs)  # a shadow, to the box's right


def test_the_camera_model_is_deterministic_for_a_seed_and_adds_noise_and_vignetting():
    from cornet.synth.sensor import apply_sensor, vignetting

    grey = np.full((120, 160, 3), 128, np.uint8)
    a = apply_sensor(grey, np.random.default_rng(1))
    assert a.shape == grey.shape and a.dtype == np.uint8
    assert np.array_equal(a, apply_sensor(grey, np.random.default_rng(1)))
    assert not np.array_equal(a, apply_sensor(grey, np.random.default_rng(2)))
    stds = [apply_sensor(grey, np.random.default_rng(s))[40:80, 60:100].std() for s in range(6)]
    assert np.median(stds) > 0.5  # noise
    gain = vignetting(120, 160, 0.4)
    assert gain[60, 80] == pytest.approx(1.0, abs=0.01) and gain[0, 0] == pytest.approx(0.6, abs=0.01)


def test_photo_datasets_are_the_same_bytes_made_twice(tmp_path):
    job = SynthJob(PHOTO, images=2, seed=7, images_per_scene=2)
    for name in ("a", "b"):
        synthesize(tmp_path / name, job, TLESS_MODELS, workers=1, progress=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert any(p.suffix == ".jpg" for p in files)
    for path in files:
        assert (tmp_path / "a" / path).read_bytes() == (tmp_path / "b" / path).read_bytes(), path
