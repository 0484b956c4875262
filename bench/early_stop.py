"""How sure is a clear pose? The threshold of ``PoseSettings.clear_confidence``, chosen on data.

    python bench/early_stop.py [--scenes 30] [--first-scene 1000] [--clutter-images 5]
                               [--precision 0.95] [--csv results/early_stop.csv] [--checkpoint PT]

The pose search runs its cheap search first (``PoseSettings.searches()``) and stops there
when the best pose's confidence reaches ``clear_confidence``. This bench runs that first search
alone on validation scenes that no other bench uses: ``--scenes`` single-object scenes of each
unseen object (7, 8, 20, 26, 29; seeds from ``--first-scene``, after those of
bench/single_object.py) and ``--clutter-images`` images of each scene of the rendered protocol
(scene seed 7, not its 2019 or 2020). For each search it records the best pose's confidence
and whether that pose lies within 10% of the diameter of an instance of the object (ADD-S), and
prints, per threshold, the share of searches that would stop and how often a stopping pose is
right; the least threshold whose stopping poses are right ``--precision`` of the time or more in
both kinds of scene is the one to ship.
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np

from cornet.assets import TLESS_MODELS
from cornet.detector.infer import Detector
from cornet.eval.metrics import add_symmetric
from cornet.io import write_csv
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.pose import PoseSettings
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.protocol import SCENE_TARGETS, scene_job, single_object_settings

OBJECTS = (7, 8, 20, 26, 29)
CLUTTER_SEED = 7
THRESHOLDS = np.round(np.arange(0.30, 0.905, 0.025), 3)


def _error(pose, instances, points, symmetries, diameter: float) -> float:
    """The least ADD-S (× diameter) of ``pose`` to any of the object's ``instances`` (poses)."""
    return min(add_symmetric(pose.R, pose.t, t.R, t.t, points, symmetries) / diameter for t in instances)


def _scenes(args):
    """(kind, scene label, SceneMaker, scene id, image id, target ids) of every validation image."""
    for obj_id in OBJECTS:
        for seed in range(args.first_scene, args.first_scene + args.scenes):
            job = SynthJob(single_object_settings(obj_id), images=1, seed=seed)
            yield "single", f"obj {obj_id} seed {seed}", job, 0, 0, (obj_id,)
    for scene_id, targets in SCENE_TARGETS.items():
        job = scene_job(scene_id, args.clutter_images, CLUTTER_SEED)
        for im_id in range(args.clutter_images):
            yield "clutter", f"scene {scene_id} image {im_id}", job, scene_id, im_id, targets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=30, help="single-object scenes per object (default: 30)")
    parser.add_argument("--first-scene", type=int, default=1000, help="seed of the first one (default: 1000)")
    parser.add_argument("--clutter-images", type=int, default=5, help="images per protocol scene (default: 5)")
    parser.add_argument("--precision", type=float, default=0.95, help="share of stopping poses right (default: 0.95)")
    parser.add_argument("--csv", default="results/early_stop.csv", help="one row per search (default: %(default)s)")
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    args = parser.parse_args()
    warnings.simplefilter("ignore", MeshWarning)
    detector = Detector(args.checkpoint)
    settings = PoseSettings.for_detector(detector)
    first = replace(settings.searches()[0], max_results=settings.max_results)
    print(f"the first search: {first.max_refined} clusters refined, {first.max_scored} scored, "
          f"{first.image_refine_top} refined against the image, {first.label_orders} orders")  # fmt: skip
    rows = []
    symmetries: dict[int, tuple] = {}
    job_made, maker = None, None
    for kind, label, job, scene_id, im_id, targets in _scenes(args):
        if job is not job_made:  # a protocol scene's images share one job
            job_made, maker = job, SceneMaker(job, TLESS_MODELS)
        scene = maker.make(scene_id, im_id)
        targets_here = [Target(o, maker.models[o], maker.corners[o]) for o in targets]
        result = run_image(scene.rgb, scene.spec.camera, targets_here, detector, settings=first)
        for target in targets_here:
            model = target.model
            if target.obj_id not in symmetries:
                symmetries[target.obj_id] = (model.sample_points(1000, seed=0), find_symmetries(model).discrete)
            points, discrete = symmetries[target.obj_id]
            instances = [o.pose for o in scene.spec.objects if o.obj_id == target.obj_id]
            poses = result.poses[target.obj_id]
            best = poses[0] if poses else None
            error = _error(best.pose, instances, points, discrete, model.diameter) if best else float("inf")
            rows.append({
                "kind": kind, "scene": label, "obj_id": target.obj_id, "instances": len(instances),
                "confidence": round(best.confidence, 5) if best else 0.0,
                "score": round(best.score, 5) if best else 0.0,
                "separation": round(best.separation, 5) if best else 0.0,
                "inliers": best.inliers if best else 0,
                "error": round(error, 5), "right": error < 0.1,
                "seconds": round(result.pose_seconds[target.obj_id], 3),
            })  # fmt: skip
        print(f"{len(rows):4d} searches; {label}: " + ", ".join(
            f"obj {r['obj_id']} conf {r['confidence']:.3f} {'right' if r['right'] else 'wrong'}"
            for r in rows[-len(targets_here):]
        ), flush=True)  # fmt: skip
    out = write_csv(args.csv, rows)
    report(rows, args.precision)
    print(f"-> {out}")


def report(rows: list[dict], precision: float) -> float | None:
    """Prints stop share and precision per threshold for each kind of scene; returns the least
    threshold whose stopping poses are right ``precision`` of the time or more in every kind."""
    kinds = sorted({r["kind"] for r in rows})
    print(f"{'threshold':>9} " + " ".join(f"{k + ' stop':>13} {k + ' right':>13}" for k in kinds))
    holds = []
    for threshold in THRESHOLDS:
        cells, held = [], True
        for kind in kinds:
            of_kind = [r for r in rows if r["kind"] == kind]
            stopping = [r for r in of_kind if r["confidence"] >= threshold]
            right = sum(r["right"] for r in stopping) / len(stopping) if stopping else float("nan")
            held &= not stopping or right >= precision
            cells.append(f"{len(stopping) / len(of_kind):>13.0%} {right:>13.1%}")
        print(f"{threshold:>9.3f} " + " ".join(cells))
        holds.append(held)
    # The least threshold from which on every higher one holds too: precision is not monotone.
    chosen = None
    for threshold, held in zip(THRESHOLDS[::-1], holds[::-1], strict=True):
        if not held:
            break
        chosen = float(threshold)
    found = {k: np.mean([r["right"] for r in rows if r["kind"] == k]) for k in kinds}
    print("the first search's best pose right: " + ", ".join(f"{k} {v:.1%}" for k, v in found.items()))
    print(f"least threshold right {precision:.0%} of the time in every kind: {chosen}")
    return chosen


if __name__ == "__main__":
    main()
