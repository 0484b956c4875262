"""The whole pipeline on clean scenes of one unseen object: how often is it found?

    python bench/single_object.py [--scenes 12] [--first-scene 0] [--checkpoint PT] [--refiner PT]
                                  [--score-threshold 0.3] [--label-orders cyclic|any]
                                  [--seed-min-convex-edges K] [--score-exponent G]
                                  [--separation-exponent E] [--no-mirrored-search] [--no-stop-when-clear]
                                  [--no-reuse-refinements] [--clear-confidence C] [--clear-min-inliers N]
                                  [--later-passes-top N]
                                  [--fast] [--depth]
                                  [--csv results/single_object.csv]
    python bench/single_object.py --compare BEFORE.csv AFTER.csv

For each of the T-LESS objects 7, 8, 20, 26, 29 (never seen in training), renders
``--scenes`` scenes with that object alone on a textured plane (no clutter, no occlusion,
camera 0.6–0.7 m away, 35–55° above the plane), runs the shipped detector and the pose
search, and prints per object: the share found within 10% of the diameter (AD{D|I}), the
share where some returned hypothesis is within 10% (the ranking's ceiling), the recall of
the visible corners (a detection whose apex lies within 8 px of a labelled apex) and the
median control-point error of those detections. With ``--depth``, the scenes' depth images
(a structured-light camera's, ``cornet.synth.depth_sensor``) go to the search too, and the
depth stage's seconds per search are printed. ``--csv`` writes one row per scene (its error,
corners, seconds), so that two detectors or settings can be compared scene by scene:
``--compare`` reads two such files and prints, on the scenes both hold, each one's found per
object, the scenes one finds and the other does not, and an exact sign test on those. A change
of the detector moves a tenth of the scenes either way, so a difference of a few scenes in 240
is no evidence (the test says how much is).
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np
from scipy.stats import binomtest

from cornet.assets import TLESS_MODELS
from cornet.corners import LABEL_ORDERS, PERMUTATIONS
from cornet.detector.infer import Detector
from cornet.eval.metrics import add_symmetric
from cornet.io import InputError, read_csv, write_csv
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.pose import PoseSettings
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.protocol import single_object_settings

OBJECTS = (7, 8, 20, 26, 29)
APEX_RADIUS_PX = 8.0


def corner_recall(labelled: np.ndarray, detected: np.ndarray) -> tuple[int, list[float]]:
    """Labelled corners (N, 7, 2) with a detection (D, 7, 2) at their apex, and those detections'
    mean control-point errors (under the best of the three orderings)."""
    errors = []
    for truth in labelled:
        if len(detected) == 0:
            break
        distance = np.linalg.norm(detected[:, 0] - truth[0], axis=1)
        nearest = int(np.argmin(distance))
        if distance[nearest] < APEX_RADIUS_PX:
            errors.append(min(np.linalg.norm(detected[nearest][p] - truth, axis=1).mean() for p in PERMUTATIONS))
    return len(errors), errors


def read_scene_rows(path: str) -> dict[tuple[int, int], bool]:
    """(obj_id, seed) → found, from a ``--csv`` of this bench."""
    try:
        rows = read_csv(path, {"obj_id", "seed", "found"}, "rows of bench/single_object.py --csv")
    except InputError as error:
        raise SystemExit(f"error: {error}") from None
    return {(int(r["obj_id"]), int(r["seed"])): r["found"] == "1" for r in rows}


def compare(before: dict[tuple[int, int], bool], after: dict[tuple[int, int], bool]) -> str:
    """The report of ``--compare``: found per object on the common scenes, the scenes found by
    one alone, and the two-sided exact sign test's p on those (the chance of a split at least
    as uneven between two equally good versions)."""
    scenes = sorted(set(before) & set(after))
    if not scenes:
        raise SystemExit("error: the two files hold no scene in common")
    objects = sorted({obj for obj, _ in scenes})
    lines = [f"{'':>8} " + " ".join(f"{obj:>5}" for obj in objects) + f" {'all':>9}"]
    for name, rows in (("before", before), ("after", after)):
        per_object = [sum(rows[s] for s in scenes if s[0] == obj) for obj in objects]
        found = sum(rows[s] for s in scenes)
        lines.append(f"{name:>8} " + " ".join(f"{n:>5}" for n in per_object) + f" {found:>4}/{len(scenes)}")
    gained = [s for s in scenes if after[s] and not before[s]]
    lost = [s for s in scenes if before[s] and not after[s]]
    for name, which in (("found after alone", gained), ("found before alone", lost)):
        lines.append(f"{name}: {len(which)}" + (": " + ", ".join(f"{o}/{k}" for o, k in which) if which else ""))
    if gained or lost:
        p = binomtest(len(gained), len(gained) + len(lost)).pvalue
        lines.append(f"sign test on the {len(gained) + len(lost)} scenes that differ: p = {p:.2f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=12, help="scenes per object")
    parser.add_argument("--first-scene", type=int, default=0, help="seed of the first scene (default: 0)")
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--refiner", help="point refiner checkpoint (cornet train-refiner; default: none)")
    parser.add_argument("--score-threshold", type=float, default=0.3)
    parser.add_argument(
        "--label-orders", choices=sorted(LABEL_ORDERS), help="relabellings the search tries (default: the detector's)"
    )
    parser.add_argument(
        "--seed-min-convex-edges", type=int, help="PoseSettings.seed_min_convex_edges (default: the search's)"
    )
    parser.add_argument("--score-exponent", type=float, help="PoseSettings.score_exponent (default: the search's)")
    parser.add_argument(
        "--separation-exponent", type=float, help="PoseSettings.separation_exponent (default: the search's)"
    )
    parser.add_argument(
        "--mirrored-search", action=argparse.BooleanOptionalAction,
        help="PoseSettings.mirrored_search (default: the search's)",
    )  # fmt: skip
    parser.add_argument("--fast", action="store_true", help="PoseSettings.fast(): the smaller budgets, one search")
    parser.add_argument(
        "--stop-when-clear", action=argparse.BooleanOptionalAction,
        help="PoseSettings.stop_when_clear (default: the search's)",
    )  # fmt: skip
    parser.add_argument(
        "--reuse-refinements", action=argparse.BooleanOptionalAction,
        help="PoseSettings.reuse_refinements (default: the search's)",
    )  # fmt: skip
    parser.add_argument(
        "--clear-confidence", type=float, help="PoseSettings.clear_confidence (default: the search's)"
    )
    parser.add_argument(
        "--clear-min-inliers", type=int, help="PoseSettings.clear_min_inliers (default: the search's)"
    )
    parser.add_argument(
        "--later-passes-top", type=int,
        help="ImageRefineSettings.later_passes_top (0: every pose through every pass; default: the search's)",
    )  # fmt: skip
    parser.add_argument("--depth", action="store_true", help="give the search the scenes' depth images (RGB-D)")
    parser.add_argument("--csv", help="one row per scene: object, seed, error of the best pose, ceiling, corners, s")
    parser.add_argument(
        "--compare", nargs=2, metavar=("BEFORE", "AFTER"), help="compare two --csv files scene by scene (no search)"
    )
    args = parser.parse_args()
    if args.compare:
        print(compare(*(read_scene_rows(path) for path in args.compare)))
        return
    warnings.simplefilter("ignore", MeshWarning)
    detector = Detector(args.checkpoint, score_threshold=args.score_threshold, refiner=args.refiner)
    settings = replace(PoseSettings.for_detector(detector), label_orders=args.label_orders or detector.label_orders)
    if args.fast:
        settings = settings.fast()
    if args.seed_min_convex_edges is not None:
        settings = replace(settings, seed_min_convex_edges=args.seed_min_convex_edges)
    if args.score_exponent is not None:
        settings = replace(settings, score_exponent=args.score_exponent)
    if args.separation_exponent is not None:
        settings = replace(settings, separation_exponent=args.separation_exponent)
    if args.mirrored_search is not None:
        settings = replace(settings, mirrored_search=args.mirrored_search)
    if args.stop_when_clear is not None:
        settings = replace(settings, stop_when_clear=args.stop_when_clear)
    if args.clear_confidence is not None:
        settings = replace(settings, clear_confidence=args.clear_confidence)
    if args.clear_min_inliers is not None:
        settings = replace(settings, clear_min_inliers=args.clear_min_inliers)
    if args.reuse_refinements is not None:
        settings = replace(settings, reuse_refinements=args.reuse_refinements)
    if args.later_passes_top is not None:
        top = args.later_passes_top or None
        settings = replace(settings, image_refine=replace(settings.image_refine, later_passes_top=top))
    mirrored = ", and the mirrored ones in a second search" if settings.mirrored_search else ""
    clear = "; stops after its first search where that one's pose is clear" if settings.stop_when_clear else ""
    print(f"pose search tries the {settings.label_orders} orders{mirrored}{clear}")
    print(f"{'object':>6} {'found':>6} {'ceiling':>7} {'corner recall':>13} {'point error px':>14}")
    totals = np.zeros(4)
    all_errors: list[float] = []
    search_seconds: list[float] = []
    depth_seconds: list[float] = []
    first_only: list[bool] = []
    rows: list[dict] = []
    for obj_id in OBJECTS:
        found = ceiling = labelled = recalled = 0
        errors: list[float] = []
        symmetries = None
        for seed in range(args.first_scene, args.first_scene + args.scenes):
            job = SynthJob(single_object_settings(obj_id, label_corners=True), images=1, seed=seed)
            maker = SceneMaker(job, TLESS_MODELS)
            scene = maker.make(0, 0)
            model, truth, labels = maker.models[obj_id], scene.spec.objects[0], scene.labels[0]
            target = Target(obj_id, model, maker.corners[obj_id])
            depth = scene.depth if args.depth else None
            result = run_image(scene.rgb, scene.spec.camera, [target], detector, settings=settings, depth=depth)
            search_seconds.append(result.pose_seconds[obj_id])
            first_only.append(result.stages[obj_id].searches == 1)
            depth_seconds.append(result.stages[obj_id].depth)
            if symmetries is None:  # the same model in every scene of this object
                points, symmetries = model.sample_points(1000, seed=0), find_symmetries(model).discrete
            pose_errors = [
                add_symmetric(h.pose.R, h.pose.t, truth.pose.R, truth.pose.t, points, symmetries) / model.diameter
                for h in result.poses[obj_id]
            ]
            found += bool(pose_errors) and pose_errors[0] < 0.1
            ceiling += any(e < 0.1 for e in pose_errors)
            positives = labels.points[labels.positive]
            hits, hit_errors = corner_recall(positives, result.detections.points)
            labelled, recalled = labelled + len(positives), recalled + hits
            errors += hit_errors
            rows.append({
                "obj_id": obj_id, "seed": seed, "error": round(pose_errors[0], 4) if pose_errors else "",
                "found": int(bool(pose_errors) and pose_errors[0] < 0.1),
                "ceiling": int(any(e < 0.1 for e in pose_errors)), "corners": len(positives), "detected": hits,
                "point_error_px": round(float(np.median(hit_errors)), 2) if hit_errors else "",
                "searches": result.stages[obj_id].searches, "seconds": round(search_seconds[-1], 3),
            })  # fmt: skip
        n = args.scenes
        median = float(np.median(errors)) if errors else float("nan")
        print(f"{obj_id:>6} {found / n:>6.0%} {ceiling / n:>7.0%} {recalled / max(labelled, 1):>13.0%} {median:>14.1f}")
        totals += (found, ceiling, labelled, recalled)
        all_errors += errors
    n = args.scenes * len(OBJECTS)
    median = float(np.median(all_errors)) if all_errors else float("nan")
    print(
        f"{'all':>6} {totals[0] / n:>6.0%} {totals[1] / n:>7.0%} {totals[3] / max(totals[2], 1):>13.0%} {median:>14.1f}"
    )
    print(f"search: {np.median(search_seconds):.2f} s median, {np.percentile(search_seconds, 90):.2f} s p90", end="")
    print(f", {np.mean(first_only):.0%} stopped after the first search", end="")
    print(f"; of it the depth stage {np.median(depth_seconds):.2f} s median" if args.depth else "")
    if args.csv:
        print(f"-> {write_csv(args.csv, rows)}")


if __name__ == "__main__":
    main()
