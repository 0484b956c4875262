"""Corner detection figures: AP at IoU 0.5, recall of visible corners, control-point error,
and a breakdown of where the control points go wrong.

The control-point error of a detection is the mean distance (pixels) of its 7 points to the
matched ground truth, taking the best of the three cyclic relabellings {I, Σ1, Σ2}: the pose
search tries all three, so an ordering the network chose differently costs nothing there. A
detector trained with ``label_orders="any"`` is measured under all six (``orders``), as its
pose search tries them all.

The breakdown (:class:`PointBreakdown`) starts from the labelled positives instead of the
boxes: a positive is *detected* when a detection scored ≥ 0.5 has its apex within 8 px (one
detection per positive, nearest first). For each detected positive, under its best ordering:
the apex error; for each of the six arms (apex → control point) the angle between the
predicted and the true arm in the image and the length factor (predicted / true length, or its
inverse, whichever is ≥ 1); the arms' scale (their mean predicted length over their mean true
length, < 1 where the arms come out short: a corner's PnP then puts the object too far); and
whether a mirrored order (two axes swapped, which no rotation of the corner gives and the
pose search never tries) would fit better, and whether the arms were read on the wrong sides
of the apex: a relabelling of ``cornet.corners.REVERSED``
(p + s·a and p − s·a of some axes swapped) fits at least a fifth better than every forgiven
and every mirrored order (random errors as large as a detector's give that one time in a thousand). Grouped by the
corner's visible fraction, since partly hidden corners are where a detector is expected to do
worst, by its mean projected arm length (far, middle, near corners) and, where the labels tell
it, by the count of its convex edges: outer corners (three) look unlike inner ones (none), and
the objects a detector meets need not hold them in the shares it learnt from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from torchvision.ops import box_iou

from cornet.corners import MIRRORED, PERMUTATIONS, REVERSED


def order_errors(predicted: np.ndarray, truth: np.ndarray, orders=PERMUTATIONS) -> np.ndarray:
    """Mean distance (..., len(orders)) between ``truth`` (..., 7, 2) and ``predicted`` (..., 7, 2)
    relabelled by each of ``orders``."""
    relabelled = predicted[..., np.stack(orders), :]  # (..., O, 7, 2)
    return np.linalg.norm(relabelled - truth[..., None, :, :], axis=-1).mean(axis=-1)


def point_error(predicted: np.ndarray, truth: np.ndarray, orders=PERMUTATIONS) -> float:
    """Mean distance between (7, 2) point sets, minimised over the relabellings ``orders``."""
    return float(order_errors(predicted, truth, orders).min())


def arm_errors(predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per arm (apex → point k, k = 1..6) of two (7, 2) point sets: angle between predicted and
    true arm (degrees, 0–180) and length factor max(r, 1/r) of r = predicted / true length."""
    predicted_arms = predicted[1:] - predicted[:1]
    true_arms = truth[1:] - truth[:1]
    cross = true_arms[:, 0] * predicted_arms[:, 1] - true_arms[:, 1] * predicted_arms[:, 0]
    angles = np.degrees(np.abs(np.arctan2(cross, np.sum(true_arms * predicted_arms, axis=1))))
    ratio = np.linalg.norm(predicted_arms, axis=1) / np.maximum(np.linalg.norm(true_arms, axis=1), 1e-6)
    return angles, np.exp(np.abs(np.log(np.maximum(ratio, 1e-6))))


def arm_scale(predicted: np.ndarray, truth: np.ndarray) -> float:
    """The mean length of the six arms (apex → point k) of ``predicted`` (7, 2) over that of ``truth`` (7, 2)."""
    predicted_length = np.linalg.norm(predicted[1:] - predicted[:1], axis=1).mean()
    return float(predicted_length / max(np.linalg.norm(truth[1:] - truth[:1], axis=1).mean(), 1e-6))


VISIBLE_GROUPS = ((0.0, 0.8, "visible 50–80%"), (0.8, 0.99, "visible 80–99%"), (0.99, 1.01, "unoccluded"))
ARM_GROUPS = ((0.0, 20.0, "arms < 20 px (far)"), (20.0, 28.0, "arms 20–28 px"), (28.0, np.inf, "arms > 28 px (near)"))
CONVEXITY_GROUPS = (
    (2.5, 3.5, "3 convex edges (outer)"),
    (1.5, 2.5, "2 convex edges"),
    (0.5, 1.5, "1 convex edge"),
    (-0.5, 0.5, "no convex edge (inner)"),
)


@dataclass(frozen=True)
class BreakdownRow:
    """Figures of one group of labelled positives (NaN where nothing was detected)."""

    group: str
    positives: int
    detected: float  # share of positives with a detection
    point_median: float
    point_p90: float
    apex_median: float
    angle_median: float  # degrees, over arms
    angle_p90: float
    length_median: float  # factor ≥ 1, over arms
    length_p90: float
    scale_median: float  # mean predicted arm length / mean true one, per detected positive
    mirrored: float  # share of detected positives that a mirrored order fits better
    reversed: float  # share of detected positives whose arms a REVERSED relabelling fits a fifth better


# A reversed relabelling must fit this much better to count: with 21 of them to choose from,
# "better" alone would count noise (simulated points with a detector's 14 px error and no
# reversal: 0.1% counted at 0.8).
_REVERSED_MARGIN = 0.8


def arms_reversed(predicted: np.ndarray, truth: np.ndarray, orders=PERMUTATIONS) -> bool:
    """Whether the arms of ``predicted`` (7, 2) lie on the wrong sides of the apex of ``truth``
    (7, 2): some relabelling of ``REVERSED`` fits it ``_REVERSED_MARGIN`` times better than
    every one of ``orders`` and of the mirrored ones."""
    best = min(order_errors(predicted, truth, orders).min(), order_errors(predicted, truth, MIRRORED).min())
    return bool(order_errors(predicted, truth, REVERSED).min() < _REVERSED_MARGIN * best)


def _share(flags: list[bool], among: np.ndarray) -> float:
    return float(np.asarray(flags)[among].mean()) if among.any() else float("nan")


def _quantile(values: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


@dataclass
class PointBreakdown:
    """Accumulates, over images, each labelled positive's best detection (see module doc)."""

    max_apex_distance: float = 8.0
    min_score: float = 0.5
    orders: tuple[np.ndarray, ...] = PERMUTATIONS  # the relabellings forgiven
    visible: list[float] = field(default_factory=list)
    arm_px: list[float] = field(default_factory=list)  # mean true projected arm, per positive
    detected: list[bool] = field(default_factory=list)
    point_errors: list[float] = field(default_factory=list)  # per detected positive
    apex_errors: list[float] = field(default_factory=list)
    angles: list[np.ndarray] = field(default_factory=list)  # (6,) per detected positive
    lengths: list[np.ndarray] = field(default_factory=list)
    scales: list[float] = field(default_factory=list)
    mirrored: list[bool] = field(default_factory=list)
    reversed: list[bool] = field(default_factory=list)
    convex_edges: list[float] = field(default_factory=list)  # per positive, NaN where not known
    detected_visible: list[float] = field(default_factory=list)
    detected_arm_px: list[float] = field(default_factory=list)
    detected_convex_edges: list[float] = field(default_factory=list)

    def add(
        self,
        scores: np.ndarray,
        points: np.ndarray,
        gt_points: np.ndarray,
        gt_visible: np.ndarray,
        gt_convex_edges: np.ndarray | None = None,
    ) -> None:
        """One image: detections ``scores`` (D,), ``points`` (D, 7, 2); positives' points (G, 7, 2),
        visible fractions (G,) and, where known, their corners' counts of convex edges (G,)."""
        unknown = np.full(len(gt_points), np.nan)
        convex_edges = unknown if gt_convex_edges is None else np.asarray(gt_convex_edges, float)
        chosen = points[scores >= self.min_score]
        arm_px = np.linalg.norm(gt_points[:, 1:] - gt_points[:, :1], axis=2).mean(axis=1)
        found = np.zeros(len(gt_points), bool)
        if len(chosen) and len(gt_points):
            distance = np.linalg.norm(gt_points[:, None, 0] - chosen[None, :, 0], axis=2)  # (G, D)
            rows, cols = linear_sum_assignment(np.where(distance <= self.max_apex_distance, distance, 1e6))
            for g, d in zip(rows, cols, strict=True):
                if distance[g, d] > self.max_apex_distance:
                    continue
                found[g] = True
                errors = order_errors(chosen[d], gt_points[g], self.orders)
                predicted = chosen[d][self.orders[int(np.argmin(errors))]]
                angles, lengths = arm_errors(predicted, gt_points[g])
                self.point_errors.append(float(errors.min()))
                self.apex_errors.append(float(np.linalg.norm(predicted[0] - gt_points[g, 0])))
                self.angles.append(angles)
                self.lengths.append(lengths)
                self.scales.append(arm_scale(predicted, gt_points[g]))
                self.mirrored.append(bool(order_errors(chosen[d], gt_points[g], MIRRORED).min() < errors.min()))
                self.reversed.append(arms_reversed(chosen[d], gt_points[g], self.orders))
                self.detected_visible.append(float(gt_visible[g]))
                self.detected_arm_px.append(float(arm_px[g]))
                self.detected_convex_edges.append(float(convex_edges[g]))
        self.visible.extend(float(v) for v in gt_visible)
        self.arm_px.extend(float(a) for a in arm_px)
        self.convex_edges.extend(float(c) for c in convex_edges)
        self.detected.extend(bool(f) for f in found)

    def _row(self, group: str, among: np.ndarray, detected_among: np.ndarray) -> BreakdownRow:
        angles = np.concatenate([self.angles[i] for i in np.flatnonzero(detected_among)] or [np.zeros(0)])
        lengths = np.concatenate([self.lengths[i] for i in np.flatnonzero(detected_among)] or [np.zeros(0)])
        points = np.asarray(self.point_errors)[detected_among]
        return BreakdownRow(
            group=group,
            positives=int(among.sum()),
            detected=float(np.asarray(self.detected)[among].mean()) if among.any() else float("nan"),
            point_median=_quantile(points, 50),
            point_p90=_quantile(points, 90),
            apex_median=_quantile(np.asarray(self.apex_errors)[detected_among], 50),
            angle_median=_quantile(angles, 50),
            angle_p90=_quantile(angles, 90),
            length_median=_quantile(lengths, 50),
            length_p90=_quantile(lengths, 90),
            scale_median=_quantile(np.asarray(self.scales)[detected_among], 50),
            mirrored=_share(self.mirrored, detected_among),
            reversed=_share(self.reversed, detected_among),
        )

    def rows(self) -> list[BreakdownRow]:
        """All positives, then one row per visible-fraction group, per arm-length group and, where
        every positive's convexity is known, per count of convex edges."""
        visible, detected_visible = np.asarray(self.visible), np.asarray(self.detected_visible)
        arm_px, detected_arm_px = np.asarray(self.arm_px), np.asarray(self.detected_arm_px)
        convex, detected_convex = np.asarray(self.convex_edges), np.asarray(self.detected_convex_edges)
        result = [self._row("all", np.ones(len(visible), bool), np.ones(len(detected_visible), bool))]
        grouping = [(VISIBLE_GROUPS, visible, detected_visible), (ARM_GROUPS, arm_px, detected_arm_px)]
        if len(convex) and np.isfinite(convex).all():  # rows over a part of the positives would mislead
            grouping.append((CONVEXITY_GROUPS, convex, detected_convex))
        for groups, of_all, of_detected in grouping:
            for low, high, name in groups:
                result.append(
                    self._row(
                        name,
                        (of_all >= low) & (of_all < high),
                        (of_detected >= low) & (of_detected < high),
                    )
                )
        return result


def format_breakdown(name: str, rows: list[BreakdownRow]) -> str:
    """A Markdown table of :meth:`PointBreakdown.rows`."""
    lines = [
        f"| {name} | positives | detected | 7-point px median / p90 | apex px median "
        "| arm angle ° median / p90 | arm length × median / p90 | arms' scale median | mirrored fits better "
        "| arms reversed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.group} | {r.positives} | {r.detected:.1%} | {r.point_median:.1f} / {r.point_p90:.1f} "
            f"| {r.apex_median:.1f} | {r.angle_median:.1f} / {r.angle_p90:.1f} "
            f"| {r.length_median:.2f} / {r.length_p90:.2f} | {r.scale_median:.2f} "
            f"| {r.mirrored:.0%} | {r.reversed:.0%} |"
        )
    return "\n".join(lines)


@dataclass
class DetectionTally:
    """Accumulates matches over images; :meth:`summary` gives the figures."""

    iou_threshold: float = 0.5
    recall_score: float = 0.5
    orders: tuple[np.ndarray, ...] = PERMUTATIONS  # the relabellings forgiven
    scores: list[float] = field(default_factory=list)
    hits: list[bool] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    ground_truths: int = 0
    recalled: int = 0

    def add(
        self,
        boxes: np.ndarray,
        scores: np.ndarray,
        points: np.ndarray,
        gt_boxes: np.ndarray,
        gt_points: np.ndarray,
    ) -> None:
        import torch

        self.ground_truths += len(gt_boxes)
        order = np.argsort(-scores, kind="stable")
        if len(gt_boxes) and len(boxes):
            iou = box_iou(
                torch.as_tensor(boxes[order], dtype=torch.float32),
                torch.as_tensor(gt_boxes, dtype=torch.float32),
            ).numpy()
        else:
            iou = np.zeros((len(boxes), len(gt_boxes)))
        taken = np.zeros(len(gt_boxes), bool)
        for rank, k in enumerate(order):
            candidates = np.where(~taken & (iou[rank] >= self.iou_threshold))[0]
            hit = len(candidates) > 0
            self.scores.append(float(scores[k]))
            self.hits.append(hit)
            if hit:
                j = candidates[np.argmax(iou[rank, candidates])]
                taken[j] = True
                self.errors.append(point_error(points[k], gt_points[j], self.orders))
                if scores[k] >= self.recall_score:
                    self.recalled += 1

    def average_precision(self) -> float:
        if not self.ground_truths:
            return float("nan")
        order = np.argsort(-np.asarray(self.scores), kind="stable")
        hits = np.asarray(self.hits, float)[order]
        true_positives = np.cumsum(hits)
        precision = true_positives / np.arange(1, len(hits) + 1)
        recall = true_positives / self.ground_truths
        # All-point interpolation (VOC 2010+, COCO-like): area under the monotone precision.
        precision = np.concatenate([[1.0], precision, [0.0]])
        recall = np.concatenate([[0.0], recall, [recall[-1] if len(recall) else 0.0]])
        precision = np.maximum.accumulate(precision[::-1])[::-1]
        return float(np.sum((recall[1:] - recall[:-1]) * precision[1:]))

    def summary(self) -> dict[str, float]:
        errors = np.asarray(self.errors)
        return {
            "ap50": self.average_precision(),
            "recall": self.recalled / self.ground_truths if self.ground_truths else float("nan"),
            "point_error_median": float(np.median(errors)) if len(errors) else float("nan"),
            "point_error_p90": float(np.percentile(errors, 90)) if len(errors) else float("nan"),
            "corners": float(self.ground_truths),
        }
