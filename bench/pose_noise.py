"""How the pose search copes with imprecise corners: simulated detections with known noise.

    python bench/pose_noise.py [--scenes 10] [--workers 2] [--levels 1,1;2,4;3,8;4,14;6,20]
                               [--mirrored 0.25] [--outliers object --outlier-ratio 5]
                               [--set label_orders="'any'"]

For each of the T-LESS objects 7, 8, 20, 26, 29 (never seen in training), ``--scenes``
rendered scenes of the object alone on a textured plane, 0.6–0.8 m away. In each, for each
noise level (apex σ, other points σ, in pixels): half of the camera-facing corners, their
control points projected at the true pose with that Gaussian noise, each in a random
cyclic ordering (``--mirrored``: that share in a mirrored one instead, as a detector unsure
of a corner's handedness gives), and as many outliers again (``cornet.pose.simulate``) anywhere
in the image (``--outliers object``: within the object's box instead, ``--outlier-ratio``
times as many as true detections; the shipped detector's false detections crowd the object,
about five for each true one on the single-object bench). Found = the best-ranked pose is
within 10% of the diameter (ADD up to the symmetries found from the geometry: stricter than
T-LESS's ADI). Prints the share found per object and noise level, overall, and the mean
seconds of the search per object.
"""

from __future__ import annotations

import argparse
import ast
import time
import warnings
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from cornet.parallel import spawn_pool

OBJECTS = (7, 8, 20, 26, 29)
LEVELS = "1,1;2,4;3,8;4,14;6,20"
SPACING = 20.0


@dataclass(frozen=True)
class Trial:
    obj_id: int
    scene: int
    level: tuple[float, float]
    error: float  # × diameter
    seconds: float


_STATE: dict = {}


def _init(seed: int, overrides: dict, mirrored: float, outliers: tuple[str, float]) -> None:
    from cornet.assets import TLESS_MODELS
    from cornet.mesh import MeshWarning
    from cornet.symmetry import find_symmetries
    from cornet.synth.dataset import SceneMaker, SynthJob
    from cornet.synth.scene import SceneSettings

    warnings.simplefilter("ignore", MeshWarning)
    _STATE["overrides"] = overrides
    _STATE["mirrored"] = mirrored
    _STATE["outliers"] = outliers
    for obj_id in OBJECTS:
        settings = SceneSettings(
            objects=(obj_id,), instances=(1, 1), primitives=(0, 0), occlusion="none",
            distance_mm=(600.0, 800.0), elevation_deg=(30.0, 60.0), label_corners=False,
        )  # fmt: skip
        maker = SceneMaker(SynthJob(settings, images=1, seed=seed), TLESS_MODELS)
        model = maker.models[obj_id]
        _STATE[obj_id] = (maker, model.sample_points(1000, seed=0), find_symmetries(model).discrete)


def _run(task: tuple[int, int, list[tuple[float, float]]]) -> list[Trial]:
    from cornet.eval.metrics import add_symmetric
    from cornet.pose import PoseSettings, estimate_poses
    from cornet.pose.simulate import facing_corners, noisy_detections, object_box, outlier_detections

    obj_id, scene_index, levels = task
    maker, points, symmetries = _STATE[obj_id]
    scene = maker.make(0, scene_index)
    model, corners, truth = maker.models[obj_id], maker.corners[obj_id], scene.spec.objects[0].pose
    camera = scene.spec.camera
    trials = []
    for level_index, (apex_sigma, arm_sigma) in enumerate(levels):
        rng = np.random.default_rng([obj_id, scene_index, level_index])
        facing = facing_corners(corners, truth)
        chosen = rng.permutation(facing)[: max(1, len(facing) // 2)]
        true = noisy_detections(
            corners, chosen, truth, camera, SPACING, rng, apex_sigma, arm_sigma, _STATE["mirrored"]
        )
        where, ratio = _STATE["outliers"]
        region = object_box(model, truth, camera) if where == "object" else None
        false = outlier_detections(camera, round(ratio * len(true)), rng, region=region)
        detected = rng.permutation(np.concatenate([true, false]))
        start = time.perf_counter()
        settings = PoseSettings(spacing=SPACING, **_STATE["overrides"])
        results = estimate_poses(model, corners, detected, scene.rgb, camera, settings)
        seconds = time.perf_counter() - start
        error = np.inf
        if results:
            best = results[0].pose
            error = add_symmetric(best.R, best.t, truth.R, truth.t, points, symmetries) / model.diameter
        trials.append(Trial(obj_id, scene_index, (apex_sigma, arm_sigma), error, seconds))
    return trials


def run_trials(
    scenes: int,
    levels: list[tuple[float, float]],
    workers: int,
    seed: int = 0,
    overrides: dict | None = None,
    mirrored: float = 0.0,
    outliers: tuple[str, float] = ("image", 1.0),
) -> list[Trial]:
    tasks = [(obj_id, s, levels) for obj_id in OBJECTS for s in range(scenes)]
    overrides = overrides or {}
    if workers <= 1:
        _init(seed, overrides, mirrored, outliers)
        return _collect(map(_run, tasks), len(tasks))
    with spawn_pool(workers, _init, (seed, overrides, mirrored, outliers)) as pool:
        return _collect(pool.imap(_run, tasks), len(tasks))


def _collect(chunks, count: int) -> list[Trial]:
    """The trials of ``count`` scenes as they come, with a progress bar (a scene's searches
    at every level take 10–40 s)."""
    trials = []
    with tqdm(total=count, unit="scene", desc="pose_noise") as bar:
        for chunk in chunks:
            trials += chunk
            bar.update(1)
    return trials


def table(trials: list[Trial], levels: list[tuple[float, float]]) -> str:
    """Markdown: share found per noise level, overall and per object."""
    header = "| noise (apex σ, other σ), px | " + " | ".join(f"{a:g}, {b:g}" for a, b in levels) + " |"
    lines = [header, "|---|" + "---|" * len(levels)]

    def row(label: str, chosen: list[Trial]) -> str:
        cells = []
        for level in levels:
            at = [t for t in chosen if t.level == level]
            cells.append(f"{100 * np.mean([t.error < 0.1 for t in at]):.0f}%" if at else "-")
        return f"| {label} | " + " | ".join(cells) + " |"

    lines.append(row("found, all five objects", trials))
    for obj_id in OBJECTS:
        lines.append(row(f"object {obj_id}", [t for t in trials if t.obj_id == obj_id]))
    seconds = [np.mean([t.seconds for t in trials if t.level == level]) for level in levels]
    lines.append("| seconds per search (mean) | " + " | ".join(f"{s:.2f}" for s in seconds) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=10, help="scenes per object (default: %(default)s)")
    parser.add_argument("--levels", default=LEVELS, help="APEX,OTHER noise levels, ';' between (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default: %(default)s)")
    parser.add_argument(
        "--mirrored", type=float, default=0.0, help="share of detections in a mirrored order (default: %(default)s)"
    )
    parser.add_argument(
        "--outliers", choices=("image", "object"), default="image",
        help="where the false detections' apexes fall: anywhere in the image or within the object's box",
    )  # fmt: skip
    parser.add_argument(
        "--outlier-ratio", type=float, default=1.0, help="false detections per true one (default: %(default)s)"
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE",
        help="a PoseSettings field to change, e.g. --set inlier_tolerance=0.35 (default: the search's defaults)",
    )  # fmt: skip
    args = parser.parse_args()
    levels = [tuple(float(v) for v in item.split(",")) for item in args.levels.split(";")]
    overrides = {}
    for item in args.set:
        name, _, value = item.partition("=")
        overrides[name] = ast.literal_eval(value)
    start = time.perf_counter()
    trials = run_trials(
        args.scenes, levels, args.workers, args.seed, overrides, args.mirrored, (args.outliers, args.outlier_ratio)
    )
    print(table(trials, levels))
    print(f"{len(trials)} searches in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
