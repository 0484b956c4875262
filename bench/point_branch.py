"""Where the control-point branch's error comes from: the branch alone, on the labels' boxes.

    python bench/point_branch.py [--val data/val_new] [--images 30] [--checkpoint PT]

The detector's point branch (``Detector.points_in_boxes``) is given, for every labelled
positive of ``--images`` images of a labelled dataset (``cornet synth``; by default the
unseen objects' validation set of the README), its label's box, then variants of it, and
the error of the 7 points is measured under the best of the three cyclic orders (the mean
of the 7 distances; all positives, not only those the detector finds, so the figures run
higher than ``cornet train --eval-only``'s):

- label box: the box of the label (the points plus their margin), as a perfect box head would give;
- shifted 10% / 20%: that box's centre moved and its sides scaled by Gaussian factors of
  σ 10% / 20% of its size (the box head's proposals are of this kind);
- re-pooled 1× / 2×: from the 20% boxes, the branch run again on the box of its own points
  (a cascade: does a better box give better points?);
- true apex: the label box's points with their apex moved onto the label's, arms kept;
- true apex, best scale: and the arms scaled about it by the one factor that fits the label
  best (what is left is the arms' directions, not their lengths, which depend on depth);
- turned 0/90/180/270°: the mean of the points found in the image turned four ways (an
  error that averaging removes is noise; one that stays is the branch's reading of the corner).
"""

from __future__ import annotations

import argparse

import numpy as np

from cornet.corners import PERMUTATIONS
from cornet.data.corner_dataset import read_corner_samples
from cornet.detector.infer import Detector
from cornet.detector.metrics import order_errors
from cornet.io import read_image
from cornet.synth.labels import BOX_MARGIN, corner_boxes

ORDERS = np.stack(PERMUTATIONS)  # (3, 7)


def shifted_boxes(boxes: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Boxes (N, 4) with their centres moved and sides scaled by Gaussian factors (σ × size)."""
    size = boxes[:, 2:] - boxes[:, :2]
    centre = (boxes[:, 2:] + boxes[:, :2]) / 2 + rng.normal(0, sigma, (len(boxes), 2)) * size
    size = size * np.exp(rng.normal(0, sigma, (len(boxes), 2)))
    return np.concatenate([centre - size / 2, centre + size / 2], axis=1)


def turned_points(points: np.ndarray, turns: int, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (..., 2) of an image (width × height) in that image turned by
    ``turns`` quarter turns as ``np.rot90`` turns it (counter-clockwise)."""
    for _ in range(turns % 4):
        points = np.stack([points[..., 1], (width - 1) - points[..., 0]], axis=-1)
        width, height = height, width
    return points


def nearest_order(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``points`` (N, 7, 2) relabelled by the cyclic order nearest ``reference`` (N, 7, 2)."""
    relabelled = points[:, ORDERS]  # (N, 3, 7, 2)
    distance = np.linalg.norm(relabelled - reference[:, None], axis=3).mean(axis=2)
    return relabelled[np.arange(len(points)), distance.argmin(axis=1)]


def with_true_apex(points: np.ndarray, truth: np.ndarray, best_scale: bool) -> np.ndarray:
    """Points (N, 7, 2), in the order nearest ``truth``, moved so the apex is the label's;
    with ``best_scale`` the arms scaled by the least-squares factor that fits the label's."""
    points = nearest_order(points, truth)
    arms, true_arms = points[:, 1:] - points[:, :1], truth[:, 1:] - truth[:, :1]
    scale = np.ones((len(points), 1, 1))
    if best_scale:
        scale[:, 0, 0] = (arms * true_arms).sum(axis=(1, 2)) / np.maximum((arms**2).sum(axis=(1, 2)), 1e-9)
    return np.concatenate([truth[:, :1], truth[:, :1] + scale * arms], axis=1)


def errors(points: np.ndarray, truth: np.ndarray) -> list[float]:
    return [float(order_errors(p, t).min()) for p, t in zip(points, truth, strict=True)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--val", default="data/val_new", help="a labelled dataset (cornet synth)")
    parser.add_argument("--images", type=int, default=30)
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    detector = Detector(args.checkpoint)
    samples, _ = read_corner_samples(args.val)
    rng = np.random.default_rng(args.seed)
    rows: dict[str, list[float]] = {}
    for sample in samples[: args.images]:
        if len(sample.boxes) == 0:
            continue
        image, truth = read_image(sample.rgb_path), sample.points
        height, width = image.shape[:2]
        label_box = detector.points_in_boxes(image, sample.boxes)
        found = {"label box": label_box}
        for sigma in (0.1, 0.2):
            found[f"shifted {sigma:.0%}"] = detector.points_in_boxes(image, shifted_boxes(sample.boxes, sigma, rng))
        repooled = found["shifted 20%"]
        for times in (1, 2):
            repooled = detector.points_in_boxes(image, corner_boxes(repooled, BOX_MARGIN))
            found[f"re-pooled {times}x"] = repooled
        found["true apex"] = with_true_apex(label_box, truth, best_scale=False)
        found["true apex, best scale"] = with_true_apex(label_box, truth, best_scale=True)
        turned = [label_box]
        for turns in (1, 2, 3):
            box_corners = sample.boxes[:, [[0, 1], [2, 1], [0, 3], [2, 3]]]  # (N, 4, 2)
            seen = turned_points(box_corners, turns, width, height)
            boxes = np.concatenate([seen.min(axis=1), seen.max(axis=1)], axis=1)
            points = detector.points_in_boxes(np.ascontiguousarray(np.rot90(image, turns)), boxes)
            size = (width, height) if turns % 2 == 0 else (height, width)
            turned.append(nearest_order(turned_points(points, 4 - turns, *size), label_box))
        found["turned 0/90/180/270, mean"] = np.mean(turned, axis=0)
        for name, points in found.items():
            rows.setdefault(name, []).extend(errors(points, truth))

    count = len(rows["label box"])
    print(f"{args.val}: {count} labelled positives in {min(args.images, len(samples))} images; 7-point error, px")
    print(f"{'the branch is given':<30} {'median':>7} {'p90':>7}")
    for name, values in rows.items():
        print(f"{name:<30} {np.median(values):7.1f} {np.percentile(values, 90):7.1f}")


if __name__ == "__main__":
    main()
