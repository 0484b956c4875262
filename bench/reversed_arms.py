"""Which corners a point refiner reads with its arms reversed, by the convexity of their edges.

    python bench/reversed_arms.py --refiner runs/NAME/refiner.pt [--data data/val_new]
                                  [--images 30] [--figure reversed.png]

For every labelled positive of the first ``--images`` images of ``--data`` (a dataset of
``cornet synth``), the refiner reads the corner from a patch centred on the label's apex moved
by σ 3 px (as ``cornet train-refiner`` validates); the reading counts as *reversed* when a
relabelling of ``cornet.corners.REVERSED`` (p + s·a and p − s·a of some axes swapped) fits it a
fifth better than every cyclic and mirrored order (``cornet.detector.metrics.arms_reversed``,
the rule of the detector's breakdown in ``cornet train --eval-only``). Prints the refiner's
validation figures on the same images (7-point, apex, arm angle) and the share of reversed by
the number of the corner's convex edges (``Corners.edge_convex``, from the dataset's own
models) and by object; ``--figure`` draws
reversed readings of corners with at most one convex edge (label: thick, green for p + s·a,
red for p − s·a; reading: thin, cyan and magenta).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import cv2
import numpy as np

from cornet.corners import LABEL_ORDERS, extract_corners
from cornet.data.corner_dataset import read_corner_samples
from cornet.detector.checkpoint import load_refiner
from cornet.detector.metrics import arms_reversed
from cornet.detector.refiner_train import evaluate_refiner
from cornet.errors import CornetError
from cornet.io import read_image, write_image
from cornet.mesh import MeshWarning, load_mesh


def _drawn(image: np.ndarray, truth: np.ndarray, reading: np.ndarray, zoom: int = 2, half: int = 64) -> np.ndarray:
    padded = cv2.copyMakeBorder(image, half, half, half, half, cv2.BORDER_CONSTANT)
    x0, y0 = np.round(truth[0]).astype(int) - half
    tile = cv2.resize(padded[y0 + half : y0 + 3 * half, x0 + half : x0 + 3 * half], None, fx=zoom, fy=zoom,
                      interpolation=cv2.INTER_NEAREST)  # fmt: skip

    def at(point: np.ndarray) -> tuple[int, int]:
        return int((point[0] - x0) * zoom), int((point[1] - y0) * zoom)

    label, read = (truth, 3, (0, 220, 0), (230, 0, 0)), (reading, 1, (0, 255, 255), (255, 0, 255))
    for points, width, plus, minus in (label, read):
        for k in range(1, 7):
            cv2.line(tile, at(points[0]), at(points[k]), plus if k <= 3 else minus, width, cv2.LINE_AA)
    return tile


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--refiner", required=True)
    parser.add_argument("--data", default="data/val_new")
    parser.add_argument("--images", type=int, default=30)
    parser.add_argument("--figure")
    args = parser.parse_args()
    warnings.simplefilter("ignore", MeshWarning)
    try:
        refiner, _ = load_refiner(args.refiner)
        samples, _ = read_corner_samples(args.data)
    except CornetError as error:
        raise SystemExit(str(error)) from None
    forgiven = LABEL_ORDERS[refiner.config.label_orders]
    root = Path(args.data)
    corners = {}  # obj id → its Corners, in the order of the labels' corner ids
    rng = np.random.default_rng(0)
    rows, tiles = [], []
    for sample in samples[: args.images]:
        if not len(sample.points):
            continue
        image = read_image(sample.rgb_path)
        truth = sample.points.astype(np.float64)
        start = truth.copy()
        start[:, 0] += rng.normal(0.0, 3.0, (len(truth), 2))
        readings = refiner.refine(image, start, detector_share=0.0)
        for obj_id, corner_id, reading, true in zip(sample.obj_ids, sample.corner_ids, readings, truth, strict=True):
            if obj_id not in corners:
                corners[obj_id] = extract_corners(load_mesh(root / "models" / f"obj_{obj_id:06d}.ply"))
            convex_edges = int(corners[obj_id].edge_convex[corner_id].sum())
            reversed_ = arms_reversed(reading, true, forgiven)
            rows.append((obj_id, convex_edges, reversed_))
            if args.figure and reversed_ and convex_edges <= 1 and len(tiles) < 4:
                tiles.append(_drawn(image, true, reading))
    table = np.array(rows)
    figures = evaluate_refiner(refiner, samples, args.images, apex_jitter_px=3.0)  # the same draw of the start
    print(f"the refiner alone: 7-point {figures['point_error_median']:.2f} / {figures['point_error_p90']:.2f} px "
          f"(median / p90), apex {figures['apex_error_median']:.2f} px, arm angle {figures['arm_angle_median']:.1f}° / "
          f"{figures['arm_angle_p90']:.1f}°")  # fmt: skip
    print(f"{len(table)} labelled positives of {args.data}, {table[:, 2].mean():.0%} read with arms reversed")
    print("| convex edges | positives | arms reversed |\n|---|---|---|")
    for edges in range(4):
        among = table[:, 1] == edges
        if among.any():
            print(f"| {edges} | {among.sum()} | {table[among, 2].mean():.0%} |")
    print("| object | positives | arms reversed |\n|---|---|---|")
    for obj_id in sorted(set(table[:, 0])):
        among = table[:, 0] == obj_id
        print(f"| {obj_id} | {among.sum()} | {table[among, 2].mean():.0%} |")
    if args.figure and tiles:
        write_image(args.figure, np.hstack(tiles))
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
