"""Corner detection figures: AP at IoU 0.5, recall of visible corners, control-point error.

The control-point error of a detection is the mean distance (pixels) of its 7 points to the
matched ground truth, taking the best of the three cyclic relabellings {I, Σ1, Σ2}: the pose
search tries all three, so an ordering the network chose differently costs nothing there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from torchvision.ops import box_iou

from cornet.corners import PERMUTATIONS


def point_error(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Mean distance between (7, 2) point sets, minimised over the Σ relabellings."""
    return float(min(np.linalg.norm(predicted[list(p)] - truth, axis=1).mean() for p in PERMUTATIONS))


@dataclass
class DetectionTally:
    """Accumulates matches over images; :meth:`summary` gives the figures."""

    iou_threshold: float = 0.5
    recall_score: float = 0.5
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
                self.errors.append(point_error(points[k], gt_points[j]))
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
