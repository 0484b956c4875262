"""Tune the pose search on a synthetic validation set with ground truth.

    python scripts/tune_pose.py --data data/val_new --images 30 [--checkpoint PT]

Detects corners once per image, then runs the pose search for every annotated object under
several inlier tolerances and prints the share of instances found within 10% of the
diameter (AD{D|I}, symmetries from the geometry) and the time per object.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from cornet.corners import extract_corners
from cornet.data.bop import BopDataset
from cornet.detector.infer import Detector
from cornet.eval.metrics import add, adi
from cornet.mesh import MeshWarning
from cornet.pose import PoseSettings, estimate_poses
from cornet.pose.score import image_gradients
from cornet.symmetry import find_symmetries


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", default="data/val_new")
    parser.add_argument("--split", default="train_synth")
    parser.add_argument("--images", type=int, default=30)
    parser.add_argument("--checkpoint")
    parser.add_argument("--tolerances", default="0.25,0.35,0.5")
    parser.add_argument("--apex-weights", default="1,6")
    parser.add_argument("--schedules", default="1,1;2,1.5,1", help="refinement tolerance factors, ';' between")
    parser.add_argument("--min-visib", type=float, default=0.5)
    args = parser.parse_args()
    warnings.simplefilter("ignore", MeshWarning)
    dataset = BopDataset(args.data, args.split)
    detector = Detector(args.checkpoint)
    records = [r for s in dataset.scene_ids for r in dataset.images(s)][: args.images]
    objects = sorted({g.obj_id for r in records for g in r.gts})
    models = {i: dataset.model(i) for i in objects}
    corners = {i: extract_corners(m) for i, m in models.items()}
    symmetric = {i: bool(find_symmetries(m).discrete) for i, m in models.items()}
    points = {i: m.sample_points(1000, seed=0) for i, m in models.items()}
    cache = []
    for record in records:
        image = record.rgb()
        cache.append((record, image, detector.detect(image), image_gradients(image)))
    grid = [
        (float(t), float(w), tuple(float(f) for f in schedule.split(",")))
        for t in args.tolerances.split(",")
        for w in args.apex_weights.split(",")
        for schedule in args.schedules.split(";")
    ]
    for tolerance, apex_weight, schedule in grid:
        settings = replace(
            PoseSettings(spacing=detector.spacing),
            inlier_tolerance=tolerance, apex_weight=apex_weight, refine_schedule=schedule,
        )  # fmt: skip
        hits, total, seconds = 0, 0, 0.0
        for record, image, detections, gradient in cache:
            for obj_id in sorted({g.obj_id for g in record.gts}):
                truths = [g for g in record.gts if g.obj_id == obj_id and (g.visib_fract or 0) >= args.min_visib]
                if not truths:
                    continue
                start = time.perf_counter()
                found = estimate_poses(
                    models[obj_id], corners[obj_id], detections.points, image, record.camera, settings, None, gradient
                )[: len(truths)]
                seconds += time.perf_counter() - start
                error = adi if symmetric[obj_id] else add
                for truth in truths:
                    total += 1
                    best = min(
                        (error(f.pose.R, f.pose.t, truth.pose.R, truth.pose.t, points[obj_id]) for f in found),
                        default=np.inf,
                    )
                    hits += best < 0.1 * models[obj_id].diameter
        share = 100 * hits / max(total, 1)
        print(
            f"tolerance {tolerance}, apex weight {apex_weight}, schedule {schedule}: {share:.1f}% of {total} "
            f"instances within 10% of the diameter; {seconds / max(total, 1):.2f} s per object"
        )


if __name__ == "__main__":
    main()
