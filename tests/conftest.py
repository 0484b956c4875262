"""Shared fixtures: small meshes with known corners, the bundled T-LESS models, a way to
hide an installed optional package, and a training run killed part way and resumed."""

from __future__ import annotations

import builtins
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import trimesh

from cornet.mesh import CadModel, from_trimesh


def l_block(height: float = 30.0) -> CadModel:
    """An L-shaped prism: outline (0,0) (60,0) (60,20) (20,20) (20,50) (0,50), z in [0, h].

    The reflex vertex of the outline, (20, 20), gives the two concave corners.
    """
    outline = np.array([[0, 0], [60, 0], [60, 20], [20, 20], [20, 50], [0, 50]], float)
    triangles = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    mesh = trimesh.creation.extrude_triangulation(outline, triangles, height=height)
    return from_trimesh(mesh, "l_block")


def chamfered_box(half: tuple[float, float, float] = (30, 20, 15), width: float = 1.0) -> CadModel:
    """A box whose 12 edges and 8 corners are cut by chamfers ``width`` mm wide."""
    a, b, c = half
    w = width
    points = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                points += [
                    (sx * a, sy * (b - w), sz * (c - w)),
                    (sx * (a - w), sy * b, sz * (c - w)),
                    (sx * (a - w), sy * (b - w), sz * c),
                ]
    return from_trimesh(trimesh.convex.convex_hull(np.array(points)), "chamfered_box")


def cylinder(radius: float = 20.0, height: float = 50.0, sections: int = 64) -> CadModel:
    return from_trimesh(trimesh.creation.cylinder(radius, height, sections=sections), "cylinder")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Four rendered images of the training objects 19, 25, 27 with corner labels."""
    from cornet.assets import TLESS_MODELS
    from cornet.synth.dataset import SynthJob, synthesize
    from cornet.synth.scene import SceneSettings

    out = tmp_path_factory.mktemp("tiny") / "data"
    job = SynthJob(SceneSettings(objects=(19, 25, 27), instances=(3, 4), primitives=(0, 0)), images=4, seed=11)
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    return out


def kill_part_way_and_resume(script: str, data, run, read_step) -> int:
    """Run a training ``script`` (``python -c script DATA RUN [--resume]``), SIGKILL it once its
    train_log.csv holds 3 steps, then resume it to its end; returns the step of the last.pt
    it was killed with (``read_step(path)``)."""

    def logged_steps() -> int:
        log = run / "train_log.csv"
        return max(0, len(log.read_text().splitlines()) - 1) if log.exists() else 0

    process = subprocess.Popen([sys.executable, "-c", script, str(data), str(run)])
    deadline = time.monotonic() + 300
    while logged_steps() < 3 and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    stopped_at = read_step(run / "last.pt")
    subprocess.run([sys.executable, "-c", script, str(data), str(run), "--resume"], check=True)
    return stopped_at


def hide_package(monkeypatch, package: str) -> None:
    """Make ``import package`` (and its submodules) fail, as where its extra is not installed."""
    real_import = builtins.__import__

    def without(name, *args, **kwargs):
        if name == package or name.startswith(package + "."):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without)


@pytest.fixture(scope="session")
def tless_models():
    """The ten bundled T-LESS models, by obj id."""
    from cornet.assets import NEW_OBJECTS, TRAINING_OBJECTS, tless_model_path
    from cornet.mesh import MeshWarning, load_mesh

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshWarning)  # obj 7 has 8 non-manifold edges
        return {i: load_mesh(tless_model_path(i)) for i in TRAINING_OBJECTS + NEW_OBJECTS}
