"""Transfer: the detector and the pose search on scenes of a second renderer, beside the same
scenes drawn by cornet's own.

    python bench/transfer.py [--data bench/data/pathtraced] [--checkpoint PT] [--scales 1 --scales 1,0.5]
                             [--poses single,clutter] [--pose-images 30] [--json out.json]

The path-traced sets (``scripts/pathtraced_set.py``: Blender's Cycles, committed under
``--data``) hold the unseen objects (T-LESS 7, 8, 20, 26, 29) on a table, 0.3-1.5 m away,
with soft shadows, plastic and metal, and flat print on the table and the parts. Each set's
synth_config.json makes the same scenes again with cornet's rasteriser (``cornet synth``'s
renderer, into ``--cornet-copies``, in seconds), so every figure comes in a pair that differs
in the pixels alone. Prints, per renderer and per pyramid (``--scales``, repeatable):

- ``clutter``: AP50, recall at score 0.5, the 7-point error of correct detections (box IoU
  >= 0.5, best of the detector's orders), and the labelled positives' breakdown (detected
  share, apex, arm angle) by projected arm length (near parts have long arms);
- ``printed``: no 3D corner at all, only print and corner-free shapes: detections per image
  at score >= 0.5, all of them false;
- detection seconds per image (median);
- with ``--poses``: ``single``, one object alone, the share whose best pose is within 10% of
  the diameter (ADI for the objects' symmetries, as bench/single_object.py); ``clutter``, for
  each object in an image, whether its best pose is within 10% of one of its instances; the
  seconds per search (median, p90). ``--poses`` runs at the first ``--scales``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from cornet.assets import TLESS_MODELS
from cornet.data.bop import BopDataset
from cornet.data.corner_dataset import read_corner_samples
from cornet.detector.infer import Detector, parse_scales
from cornet.detector.metrics import ARM_GROUPS, DetectionTally, PointBreakdown
from cornet.eval.metrics import add_symmetric
from cornet.io import read_image, read_json
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import CONFIG_NAME, SynthJob, synthesize

RENDERERS = ("cycles", "cornet")


def cornet_copy(pathtraced: Path, copies: Path) -> Path:
    """The same scenes as ``pathtraced`` drawn by cornet's rasteriser (made once, then reused)."""
    out = copies / pathtraced.name
    job = SynthJob.from_json(read_json(pathtraced / CONFIG_NAME))
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    return out


def detection_figures(detector: Detector, root: Path) -> dict:
    samples, _ = read_corner_samples(root)
    tally, breakdown = DetectionTally(orders=_orders(detector)), PointBreakdown(orders=_orders(detector))
    seconds = []
    for sample in samples:
        image = read_image(sample.rgb_path)
        start = time.perf_counter()
        found = detector.detect(image)
        seconds.append(time.perf_counter() - start)
        tally.add(found.boxes, found.scores, found.points, sample.boxes, sample.points)
        breakdown.add(found.scores, found.points, sample.points, sample.visible, sample.convex_edges)
    rows = {r.group: r for r in breakdown.rows()}
    arm_groups = {name: rows[name] for _, _, name in ARM_GROUPS}
    return {
        **tally.summary(),
        "seconds_median": float(np.median(seconds)),
        "groups": {
            name: {
                "positives": r.positives,
                "detected": r.detected,
                "point_median": r.point_median,
                "apex_median": r.apex_median,
                "angle_median": r.angle_median,
            }
            for name, r in {"all": rows["all"], **arm_groups}.items()
        },
    }


def _orders(detector: Detector):
    from cornet.corners import LABEL_ORDERS

    return LABEL_ORDERS[detector.label_orders]


def _records(root: Path) -> tuple[BopDataset, list]:
    """Every image of a set made by ``cornet synth``, scene by scene."""
    dataset = BopDataset(root, SynthJob.from_json(read_json(root / CONFIG_NAME)).split)
    return dataset, [record for scene_id in dataset.scene_ids for record in dataset.images(scene_id)]


def false_detections(detector: Detector, root: Path, threshold: float = 0.5) -> float:
    _, records = _records(root)
    counts = [int((detector.detect(record.rgb()).scores >= threshold).sum()) for record in records]
    return float(np.mean(counts))


def pose_figures(detector: Detector, root: Path, kind: str, images: int) -> dict:
    """Found within 10% of the diameter: the best pose of each object in each image."""
    dataset, records = _records(root)
    targets: dict[int, Target] = {}
    geometry: dict[int, tuple[np.ndarray, list]] = {}
    found, seconds = [], []
    for record in records[:images]:
        image = record.rgb()
        present = sorted({g.obj_id for g in record.gts})
        for obj_id in present:
            if obj_id not in targets:
                model = dataset.model(obj_id)
                targets[obj_id] = Target.from_model(obj_id, model)
                geometry[obj_id] = (model.sample_points(1000, seed=0), find_symmetries(model).discrete)
        result = run_image(image, record.camera, [targets[i] for i in present], detector)
        for obj_id in present:
            model, (points, symmetries) = targets[obj_id].model, geometry[obj_id]
            hypotheses = result.poses[obj_id]
            seconds.append(result.pose_seconds[obj_id])
            if not hypotheses:
                found.append(False)
                continue
            best = hypotheses[0].pose
            errors = [
                add_symmetric(best.R, best.t, g.pose.R, g.pose.t, points, symmetries) / model.diameter
                for g in record.gts
                if g.obj_id == obj_id
            ]
            found.append(min(errors) < 0.1)
    return {
        "kind": kind,
        "searches": len(found),
        "found": float(np.mean(found)) if found else float("nan"),
        "seconds_median": float(np.median(seconds)) if seconds else float("nan"),
        "seconds_p90": float(np.percentile(seconds, 90)) if seconds else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--data", default="bench/data/pathtraced", help="the path-traced sets (default: %(default)s)"
    )
    parser.add_argument(
        "--cornet-copies", default="data/transfer_cornet",
        help="where the same scenes drawn by cornet's renderer are made (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--scales", action="append", help="a detection pyramid, e.g. 1,0.5; repeat to compare")
    parser.add_argument("--poses", default="", help="pose figures on these sets: single, clutter (default: none)")
    parser.add_argument("--pose-images", type=int, default=30, help="images per set for --poses")
    parser.add_argument("--renderers", default="cycles,cornet")
    parser.add_argument("--json", help="write every figure to this JSON file too")
    args = parser.parse_args()
    warnings.simplefilter("ignore", MeshWarning)
    data, copies = Path(args.data), Path(args.cornet_copies)
    pyramids = [parse_scales(s) for s in (args.scales or ["1"])]
    renderers = [r for r in args.renderers.split(",") if r]
    roots = {
        (renderer, name): data / name if renderer == "cycles" else cornet_copy(data / name, copies)
        for renderer in renderers
        for name in ("clutter", "single", "printed")
    }
    results: dict = {"checkpoint": args.checkpoint or "shipped", "detection": [], "poses": []}
    print("| renderer | scales | AP50 | recall | 7-point px median / p90 | false detections / image, printed "
          "| detection s / image |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    groups_lines = []
    for scales in pyramids:
        label = ",".join(f"{s:g}" for s in scales)
        detector = Detector(args.checkpoint, score_threshold=0.0, scales=scales)
        for renderer in renderers:
            figures = detection_figures(detector, roots[renderer, "clutter"])
            figures["false_per_image"] = false_detections(detector, roots[renderer, "printed"])
            figures.update(renderer=renderer, scales=list(scales))
            results["detection"].append(figures)
            print(
                f"| {renderer} | {label} | {figures['ap50']:.3f} | {figures['recall']:.3f} | "
                f"{figures['point_error_median']:.1f} / {figures['point_error_p90']:.1f} | "
                f"{figures['false_per_image']:.1f} | {figures['seconds_median']:.2f} |",
                flush=True,
            )
            for name, g in figures["groups"].items():
                groups_lines.append(
                    f"| {renderer} | {label} | {name} | {g['positives']} | {g['detected']:.1%} | "
                    f"{g['point_median']:.1f} | {g['apex_median']:.1f} | {g['angle_median']:.1f} |"
                )
    print("\nLabelled positives with a detection (score >= 0.5, apex within 8 px), by projected arm length:\n")
    print("| renderer | scales | group | positives | detected | 7-point px median | apex px median | arm angle ° |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(groups_lines))
    kinds = [k for k in args.poses.split(",") if k]
    if kinds:
        detector = Detector(args.checkpoint, scales=pyramids[0])
        print(f"\nPose search, detections at scales {','.join(f'{s:g}' for s in pyramids[0])}:\n")
        print("| renderer | set | searches | found within 10% | search s median / p90 |")
        print("|---|---|---|---|---|")
        for kind in kinds:
            for renderer in renderers:
                figures = pose_figures(detector, roots[renderer, kind], kind, args.pose_images)
                figures["renderer"] = renderer
                results["poses"].append(figures)
                print(
                    f"| {renderer} | {kind} | {figures['searches']} | {figures['found']:.1%} | "
                    f"{figures['seconds_median']:.1f} / {figures['seconds_p90']:.1f} |",
                    flush=True,
                )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
