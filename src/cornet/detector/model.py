"""Faster R-CNN for generic corners, with a control-point branch beside the box head.

The branch is a two-layer perceptron on each RoI's pooled features predicting the 7 control
points (7 × 2), in coordinates normalised to the RoI box: ``((x - x0) / w - 0.5,
(y - y0) / h - 0.5)``. It is trained on positive RoIs (those matched to a corner) with a
smooth-L1 loss (β = 0.05) rather than a squared one: early in training many positives
cover a corner loosely and their targets are far off; smooth-L1 keeps their gradients
bounded, as Faster R-CNN's own box regression does. The loss takes the best of the three
relabellings of the target (``control_point_loss``).

Images are not resized (the transform only normalises): corners have a physical size, so
the scale seen in training must be the scale at test time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models.detection import FasterRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.roi_heads import RoIHeads, fastrcnn_loss
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.ops import MultiScaleRoIAlign

from cornet.corners import PERMUTATIONS
from cornet.detector.backbone import build_backbone

NUM_POINTS = 7
CONTROL_POINT_BETA = 0.05


@dataclass(frozen=True)
class DetectorConfig:
    """The architecture; stored in every checkpoint."""

    backbone: str = "efficientnet_lite0"
    fpn_channels: int = 128
    anchor_sizes: tuple[int, ...] = (24, 48, 96, 192)
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    head_hidden: int = 1024
    point_hidden: int = 512
    detections_per_image: int = 100
    score_threshold: float = 0.05
    # Corners crowd: the boxes of two true corners a few pixels apart overlap by more than
    # the usual 0.4 IoU (0.4 kept 35% of the visible corners of unseen objects, 0.7 kept 55%).
    nms_threshold: float = 0.7
    # RoIs sampled per training image, and the share of positives: corners crowd the images,
    # and every positive RoI also trains the control-point branch.
    roi_batch_per_image: int = 256
    roi_positive_fraction: float = 0.5


def encode_points(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Image points (N, 7, 2) → coordinates relative to boxes (N, 4) [x0, y0, x1, y1]."""
    origin = boxes[:, None, :2]
    size = (boxes[:, None, 2:] - boxes[:, None, :2]).clamp(min=1e-3)
    return (points - origin) / size - 0.5


def decode_points(codes: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode_points`: (N, 7, 2) codes and (N, 4) boxes → image points."""
    origin = boxes[:, None, :2]
    size = (boxes[:, None, 2:] - boxes[:, None, :2]).clamp(min=1e-3)
    return (codes + 0.5) * size + origin


def control_point_loss(codes: torch.Tensor, wanted: torch.Tensor) -> torch.Tensor:
    """Smooth-L1 between predicted and wanted codes (P, 7, 2), summed over the 14 numbers,
    the least over the relabellings {I, Σ1, Σ2} of the target, averaged over RoIs.

    The canonical order of a label flips where two axes point equally near the image's up
    direction; a loss bound to it would pull predictions near such views towards the average
    of two orders, which is no corner. The pose search tries all three orders anyway.
    """
    table = torch.as_tensor(np.stack(PERMUTATIONS), device=wanted.device)  # (3, 7)
    relabelled = wanted[:, table]  # (P, 3, 7, 2)
    per_order = F.smooth_l1_loss(
        codes[:, None].expand_as(relabelled), relabelled, beta=CONTROL_POINT_BETA, reduction="none"
    )
    return per_order.sum(dim=(2, 3)).min(dim=1).values.mean()


class ControlPointHead(nn.Module):
    """Two fully connected layers: pooled RoI features (N, C, 7, 7) → codes (N, 7, 2)."""

    def __init__(self, in_features: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, 2 * NUM_POINTS)
        nn.init.normal_(self.fc2.weight, std=0.001)
        nn.init.zeros_(self.fc2.bias)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        hidden = F.relu(self.fc1(features.flatten(1)))
        return self.fc2(hidden).view(-1, NUM_POINTS, 2)


class CornerRoIHeads(RoIHeads):
    """torchvision's RoI heads plus the control-point branch."""

    def __init__(self, *args, point_roi_pool: nn.Module, point_head: ControlPointHead, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.point_roi_pool = point_roi_pool
        self.point_head = point_head

    def forward(self, features, proposals, image_shapes, targets=None):
        if self.training:
            if targets is None:
                raise ValueError("training needs targets")
            proposals, matched_idxs, labels, regression_targets = self.select_training_samples(proposals, targets)
        box_features = self.box_head(self.box_roi_pool(features, proposals, image_shapes))
        class_logits, box_regression = self.box_predictor(box_features)

        if self.training:
            loss_classifier, loss_box_reg = fastrcnn_loss(class_logits, box_regression, labels, regression_targets)
            positive_boxes, positive_points = [], []
            for boxes, matched, label, target in zip(proposals, matched_idxs, labels, targets, strict=True):
                positive = torch.where(label > 0)[0]
                positive_boxes.append(boxes[positive])
                positive_points.append(target["control_points"][matched[positive]])
            codes = self.point_head(self.point_roi_pool(features, positive_boxes, image_shapes))
            wanted = encode_points(torch.cat(positive_points), torch.cat(positive_boxes))
            loss_points = control_point_loss(codes, wanted) if len(wanted) else codes.sum() * 0.0
            losses = {
                "loss_classifier": loss_classifier,
                "loss_box_reg": loss_box_reg,
                "loss_points": loss_points,
            }
            return [], losses

        boxes, scores, labels = self.postprocess_detections(class_logits, box_regression, proposals, image_shapes)
        codes = self.point_head(self.point_roi_pool(features, boxes, image_shapes))
        points = decode_points(codes, torch.cat(boxes)) if len(codes) else codes
        result, start = [], 0
        for image_boxes, image_scores, image_labels in zip(boxes, scores, labels, strict=True):
            count = len(image_boxes)
            result.append(
                {
                    "boxes": image_boxes,
                    "scores": image_scores,
                    "labels": image_labels,
                    "control_points": points[start : start + count],
                }
            )
            start += count
        return result, {}


class _NoResizeTransform(GeneralizedRCNNTransform):
    """Normalise and batch images, never resize them (corner scale is physical)."""

    def resize(self, image, target=None):
        return image, target


def build_model(config: DetectorConfig = DetectorConfig(), pretrained_backbone: bool = True) -> FasterRCNN:
    """The corner detector: class-agnostic Faster R-CNN (corner vs background) + control points."""
    backbone = build_backbone(config.backbone, pretrained=pretrained_backbone, out_channels=config.fpn_channels)
    anchors = AnchorGenerator(
        sizes=tuple((s,) for s in config.anchor_sizes),
        aspect_ratios=(config.aspect_ratios,) * len(config.anchor_sizes),
    )
    model = FasterRCNN(
        backbone,
        num_classes=2,
        rpn_anchor_generator=anchors,
        box_roi_pool=MultiScaleRoIAlign(["0", "1", "2"], output_size=7, sampling_ratio=2),
        box_detections_per_img=config.detections_per_image,
        box_score_thresh=config.score_threshold,
        box_nms_thresh=config.nms_threshold,
        rpn_pre_nms_top_n_test=600,
        rpn_post_nms_top_n_test=300,
        rpn_pre_nms_top_n_train=1200,
        rpn_post_nms_top_n_train=500,
        box_batch_size_per_image=config.roi_batch_per_image,
    )
    box_head = model.roi_heads.box_head
    if config.head_hidden != 1024:
        from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead

        box_head = TwoMLPHead(config.fpn_channels * 49, config.head_hidden)
        model.roi_heads.box_predictor = FastRCNNPredictor(config.head_hidden, 2)
    heads = model.roi_heads
    model.roi_heads = CornerRoIHeads(
        heads.box_roi_pool,
        box_head,
        heads.box_predictor,
        fg_iou_thresh=0.5,
        bg_iou_thresh=0.5,
        batch_size_per_image=config.roi_batch_per_image,
        positive_fraction=config.roi_positive_fraction,
        bbox_reg_weights=None,
        score_thresh=config.score_threshold,
        nms_thresh=config.nms_threshold,
        detections_per_img=config.detections_per_image,
        point_roi_pool=MultiScaleRoIAlign(["0", "1", "2"], output_size=7, sampling_ratio=2),
        point_head=ControlPointHead(config.fpn_channels * 49, config.point_hidden),
    )
    model.transform = _NoResizeTransform(
        min_size=1, max_size=100000, image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225]
    )
    return model


def image_to_tensor(image: np.ndarray) -> torch.Tensor:
    """RGB uint8 (H, W, 3) → float tensor (3, H, W) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
