"""Two versions of cornet's source searching the same scenes in turn: seconds side by side, answers compared.

    python bench/search_ab.py BEFORE_SRC AFTER_SRC [--objects 7,8,20,26,29] [--seeds 0,3,6,9]
                              [--csv results/search_ab.csv]

BEFORE_SRC and AFTER_SRC are the ``src`` folders of two checkouts (``git worktree add
/tmp/before HEAD`` gives the committed one; ``src`` this one). Each runs in a worker process
of its own that loads the shipped detector once; the scenes are the single-object bench's
(``bench/single_object.py``: one unseen T-LESS object alone on a textured plane, seeded), and
the two workers search each scene one after the other, alternating which goes first, so that
both see the same load: on this machine two sittings differ by a quarter, two workers side by
side far less. Per scene: each version's search seconds and stage times, the best pose's
error (share of the diameter, under the object's symmetries) and how far apart the two best
poses lie (mm); then the medians, p90s and means of both. A change meant to give the same
answers should show them the same to a rounding's digits.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

STAGES = ("pnp", "inliers", "refinement", "scoring", "image_refinement", "depth_restart")  # StageTimes' fields


def _worker() -> None:
    """Reads "obj_id seed" lines, answers each with a JSON line: seconds, stages, best pose, error."""
    import warnings

    from cornet.assets import TLESS_MODELS
    from cornet.detector.infer import Detector
    from cornet.eval.metrics import add_symmetric
    from cornet.mesh import MeshWarning
    from cornet.pipeline import Target, run_image
    from cornet.pose import PoseSettings
    from cornet.symmetry import find_symmetries
    from cornet.synth.dataset import SceneMaker, SynthJob
    from cornet.synth.protocol import single_object_settings

    warnings.simplefilter("ignore", MeshWarning)
    detector = Detector(None, score_threshold=0.3)
    settings = PoseSettings.for_detector(detector)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        obj_id, seed = (int(x) for x in line.split())
        maker = SceneMaker(SynthJob(single_object_settings(obj_id, label_corners=True), images=1, seed=seed),
                           TLESS_MODELS)  # fmt: skip
        scene = maker.make(0, 0)
        model, truth = maker.models[obj_id], scene.spec.objects[0]
        result = run_image(scene.rgb, scene.spec.camera, [Target(obj_id, model, maker.corners[obj_id])], detector,
                           settings=settings)  # fmt: skip
        stages = result.stages[obj_id]
        best = result.poses[obj_id][0].pose if result.poses[obj_id] else None
        error = None
        if best is not None:
            points, symmetries = model.sample_points(1000, seed=0), find_symmetries(model).discrete
            error = add_symmetric(best.R, best.t, truth.pose.R, truth.pose.t, points, symmetries) / model.diameter
        print(json.dumps({
            "seconds": result.pose_seconds[obj_id], "searches": stages.searches,
            "stages": {name: getattr(stages, name) for name in STAGES},
            "R": None if best is None else best.R.tolist(), "t": None if best is None else best.t.tolist(),
            "error": error,
        }), flush=True)  # fmt: skip


def _start(src: str) -> subprocess.Popen:
    if not (Path(src) / "cornet" / "__init__.py").is_file():
        raise SystemExit(f"error: {src}: not a source folder of cornet (no cornet/__init__.py in it)")
    env = dict(os.environ, PYTHONPATH=str(Path(src).resolve()))
    process = subprocess.Popen([sys.executable, __file__, "--worker"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               text=True, env=env)  # fmt: skip
    _answer(process, src)
    return process


def _answer(process: subprocess.Popen, src: str) -> dict:
    line = process.stdout.readline()
    if not line:
        raise SystemExit(f"error: the worker of {src} stopped (exit status {process.wait()}); its messages are above")
    return json.loads(line)


def _pose_gap_mm(a: dict, b: dict) -> float | None:
    """How far apart (mm) the two best poses put the corners of a box of ±100 mm: the largest distance."""
    if a["R"] is None or b["R"] is None:
        return None
    box = 100.0 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    moved = [box @ np.array(p["R"]).T + np.array(p["t"]) for p in (a, b)]
    return float(np.linalg.norm(moved[0] - moved[1], axis=1).max())


def _summary(label: str, seconds: list[float]) -> str:
    values = np.array(seconds)
    median, p90 = np.median(values), np.percentile(values, 90)
    return f"{label}: {median:.2f} s median, {p90:.2f} s p90, {values.mean():.2f} s mean"


def main() -> None:
    if sys.argv[1:] == ["--worker"]:
        _worker()
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("before", help="the src folder of the version before the change")
    parser.add_argument("after", help="the src folder of the version after it")
    parser.add_argument("--objects", default="7,8,20,26,29", help="T-LESS objects (default: the unseen five)")
    parser.add_argument("--seeds", default="0,3,6,9", help="scene seeds of each object")
    parser.add_argument("--csv", help="one row per scene and version")
    args = parser.parse_args()
    scenes = [(int(o), int(s)) for o in args.objects.split(",") for s in args.seeds.split(",")]
    workers = {"before": _start(args.before), "after": _start(args.after)}
    sources = {"before": args.before, "after": args.after}
    rows: list[dict] = []
    seconds: dict[str, list[float]] = {"before": [], "after": []}
    header = ("scene", 12), ("searches", 8), ("before s", 9), ("after s", 8), ("error before", 12), ("after", 6)
    print(" ".join(f"{name:>{width}}" for name, width in header), f"{'gap mm':>7}")
    try:
        for index, (obj_id, seed) in enumerate(scenes):
            order = ("before", "after") if index % 2 == 0 else ("after", "before")
            answers = {}
            for version in order:
                workers[version].stdin.write(f"{obj_id} {seed}\n")
                workers[version].stdin.flush()
                answers[version] = _answer(workers[version], sources[version])
            for version, answer in answers.items():
                seconds[version].append(answer["seconds"])
                rows.append({"obj_id": obj_id, "seed": seed, "version": version, "seconds": round(answer["seconds"], 3),
                             "searches": answer["searches"], "error": answer["error"],
                             **{k: round(v, 3) for k, v in answer["stages"].items()}})  # fmt: skip
            gap = _pose_gap_mm(answers["before"], answers["after"])
            errors = [answers[v]["error"] for v in ("before", "after")]
            shown = ["—" if e is None else f"{e:.4f}" for e in errors]
            print(f"{f'obj {obj_id} seed {seed}':>12} {answers['after']['searches']:>8} "
                  f"{answers['before']['seconds']:>9.2f} {answers['after']['seconds']:>8.2f} {shown[0]:>12} "
                  f"{shown[1]:>6} {'—' if gap is None else f'{gap:.1e}':>7}", flush=True)  # fmt: skip
    finally:
        for process in workers.values():
            process.stdin.close()
            process.wait()
    for version in ("before", "after"):
        print(_summary(version, seconds[version]))
        stage_means = {k: np.mean([r[k] for r in rows if r["version"] == version]) for k in STAGES}
        print("    " + ", ".join(f"{k} {v:.2f}" for k, v in stage_means.items()) + " s a search (mean)")
    if args.csv:
        from cornet.io import write_csv

        print(f"-> {write_csv(args.csv, rows)}")


if __name__ == "__main__":
    main()
