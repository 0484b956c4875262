"""Faster R-CNN for generic corners, with a control-point branch beside the box head.

The branch predicts the 7 control points (7 × 2) of each RoI in coordinates normalised to
its box: ``((x - x0) / w - 0.5, (y - y0) / h - 0.5)``. Two branches (``point_head``):

- ``"fc"``, the paper's: a two-layer perceptron on the RoI's 7 × 7 pooled features;
- ``"heatmap"``, as Keypoint R-CNN: convolutions on 14 × 14 pooled features, upsampled to
  28 × 28, one map per control point; the point is the map's soft-argmax (its softmax's
  expected position), so it is sub-pixel and the same loss trains it ("integral regression").
  Convolutions keep the spatial layout a perceptron must learn to undo. Its features are
  pooled over the box grown 1.5 times about its centre, since a soft-argmax cannot reach
  outside its map and a proposal box may cut off an arm's end.
- ``"frame"``, a corner by construction: the perceptron of ``"fc"`` predicts the apex, a 3D
  rotation of the corner's frame (the 6D representation of Zhou et al., 2019) and a scale
  per image axis; the 7 points are the apex ± the scaled projections of the frame's three
  axes (a weak-perspective view, which holds to about 3% for 20 mm arms at 0.6 m). Its arms
  can never point "somewhere else entirely": every output is some corner's image. The scale
  is per axis because the codes are relative to a box of any aspect, which stretches x and y
  apart; a stretched orthographic view is still one.

Either branch is trained on positive RoIs (those matched to a corner) with a
smooth-L1 loss (β = 0.05) rather than a squared one: early in training many positives
cover a corner loosely and their targets are far off; smooth-L1 keeps their gradients
bounded, as Faster R-CNN's own box regression does. The loss takes the best of the three
cyclic relabellings of the target (``control_point_loss``), or of all six with
``label_orders="any"``: a corner's image does not always tell its handedness, and a loss
that insists on it pulls an unsure prediction towards the average of two orders.

The ``"fc"`` branch may read K corners per RoI (``point_hypotheses``) and a confidence for
each, trained by multiple-choice learning (Guzman-Rivera et al., 2012): only the reading
nearest the target learns from it (the others a twentieth as much, so none falls idle), and
the confidence learns which reading that was. Where an image could show two corners, a
single regression learns their mean, which is neither (its arms come out short, its
directions between the two); K readings can each stay one corner. Inference gives the most
confident reading.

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

from cornet.corners import LABEL_ORDERS, PERMUTATIONS
from cornet.detector.backbone import build_backbone

NUM_POINTS = 7
CONTROL_POINT_BETA = 0.05
# Multiple-choice learning: the share of the loss the readings that did not win get, and the
# weight of the confidence's cross-entropy beside the points' loss.
OTHER_READINGS_SHARE = 0.05
CONFIDENCE_WEIGHT = 0.5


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
    point_head: str = "fc"  # or "heatmap", "frame"
    # Positive RoIs per image that train the control-point branch (drawn at random): many
    # cover the same corner, and the heatmap branch costs ~35 M multiply-adds per RoI.
    point_rois_per_image: int = 256
    label_orders: str = "cyclic"  # or "any": see cornet.corners.LABEL_ORDERS
    point_hypotheses: int = 1  # corners the "fc" branch reads per RoI, the most confident given
    # The RoIs that train the control-point branch: the positive proposals, or ("labels") each
    # label's own box moved and scaled by 10% (σ) four times, nearer the box head's output
    # that the branch reads at inference than a proposal at IoU 0.5 is.
    point_roi_source: str = "proposals"
    # The control-point loss of corners with at most one convex edge (inner corners, a step's
    # foot), where unseen objects' errors sit, weighted this many times; 1: as any other corner.
    hard_corner_weight: float = 1.0


POINT_HEADS = ("fc", "heatmap", "frame")
POINT_ROI_SOURCES = ("proposals", "labels")
LABEL_BOX_JITTER = 0.1
LABEL_BOX_COPIES = 4
HARD_CORNER_CONVEX_EDGES = 1  # corners with at most this many convex edges count as hard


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


def reading_losses(
    codes: torch.Tensor, wanted: torch.Tensor, orders=PERMUTATIONS, point_weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Smooth-L1 between each of K readings (P, K, 7, 2) and the wanted codes (P, 7, 2),
    summed over the 14 numbers (each point's two weighted by ``point_weights`` (7,), if given),
    the least over the relabellings ``orders`` of the target: (P, K).

    The canonical order of a label flips where two axes point equally near the image's up
    direction; a loss bound to it would pull predictions near such views towards the average
    of two orders, which is no corner. The pose search tries all three orders anyway.
    """
    table = torch.as_tensor(np.stack(orders), device=wanted.device)  # (O, 7)
    relabelled = wanted[:, None, table]  # (P, 1, O, 7, 2)
    per_order = F.smooth_l1_loss(
        codes[:, :, None].expand(-1, -1, len(orders), -1, -1),
        relabelled.expand(-1, codes.shape[1], -1, -1, -1),
        beta=CONTROL_POINT_BETA,
        reduction="none",
    ).sum(dim=4)  # (P, K, O, 7)
    if point_weights is not None:
        per_order = per_order * point_weights.to(per_order)
    return per_order.sum(dim=3).min(dim=2).values


def roi_mean(values: torch.Tensor, roi_weights: torch.Tensor | None = None) -> torch.Tensor:
    """The mean of per-RoI ``values`` (P,), weighted by ``roi_weights`` (P,) where given."""
    if roi_weights is None:
        return values.mean()
    return (values * roi_weights).sum() / roi_weights.sum().clamp(min=1e-9)


def control_point_loss(
    codes: torch.Tensor,
    wanted: torch.Tensor,
    orders=PERMUTATIONS,
    point_weights: torch.Tensor | None = None,
    roi_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """:func:`reading_losses` of one reading per RoI, codes (P, 7, 2), averaged over RoIs
    (weighted by ``roi_weights`` (P,) where given)."""
    return roi_mean(reading_losses(codes[:, None], wanted, orders, point_weights)[:, 0], roi_weights)


def multiple_choice_loss(
    codes: torch.Tensor,
    confidence: torch.Tensor,
    wanted: torch.Tensor,
    orders=PERMUTATIONS,
    roi_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """The loss of K readings (P, K, 7, 2) with confidence logits (P, K): the best reading's
    :func:`reading_losses`, the others' with a share of ``OTHER_READINGS_SHARE``, and the
    cross-entropy of the confidence against the best reading, averaged over RoIs (weighted by
    ``roi_weights`` (P,) where given)."""
    losses = reading_losses(codes, wanted, orders)  # (P, K)
    best = losses.min(dim=1)
    points = (1 - OTHER_READINGS_SHARE) * roi_mean(best.values, roi_weights) + OTHER_READINGS_SHARE * roi_mean(
        losses.mean(dim=1), roi_weights
    )
    confidence_loss = F.cross_entropy(confidence, best.indices, reduction="none")
    return points + CONFIDENCE_WEIGHT * roi_mean(confidence_loss, roi_weights)


def jittered_boxes(boxes: torch.Tensor, sigma: float, copies: int) -> torch.Tensor:
    """Each box (N, 4) ``copies`` times (N·copies, 4, each box's copies together), its centre
    moved and its sides scaled by Gaussian factors of σ × its size (from torch's RNG)."""
    boxes = boxes.repeat_interleave(copies, dim=0)
    size = boxes[:, 2:] - boxes[:, :2]
    centre = (boxes[:, 2:] + boxes[:, :2]) / 2 + torch.randn_like(size) * sigma * size
    half = size * torch.exp(torch.randn_like(size) * sigma) / 2
    return torch.cat([centre - half, centre + half], dim=1)


def grow_boxes(boxes: torch.Tensor, factor: float) -> torch.Tensor:
    """Boxes (N, 4) [x0, y0, x1, y1] scaled by ``factor`` about their centres."""
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    half = (boxes[:, 2:] - boxes[:, :2]) * (factor / 2)
    return torch.cat([centre - half, centre + half], dim=1)


class ControlPointHead(nn.Module):
    """Two fully connected layers: pooled RoI features (N, C, 7, 7) → codes (N, 7, 2); with
    ``hypotheses`` K > 1, K readings and a confidence each, the most confident given."""

    pool_scale = 1.0  # features pooled over the box itself
    # The confidence starts at zero (all readings alike) and must part them within a short
    # fine-tuning: its logits are scaled up, which AdamW's steps of a fixed size then move faster.
    confidence_gain = 10.0

    def __init__(self, in_features: int, hidden: int, hypotheses: int = 1) -> None:
        super().__init__()
        if hypotheses < 1:
            raise ValueError(f"point_hypotheses must be at least 1, got {hypotheses}")
        self.hypotheses = hypotheses
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, 2 * NUM_POINTS * hypotheses)
        nn.init.normal_(self.fc2.weight, std=0.001)
        nn.init.zeros_(self.fc2.bias)
        self.confidence = nn.Linear(hidden, hypotheses) if hypotheses > 1 else None
        if self.confidence is not None:
            nn.init.zeros_(self.confidence.weight)
            nn.init.zeros_(self.confidence.bias)

    def readings(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Codes (N, K, 7, 2) and confidence logits (N, K), None for one reading."""
        hidden = F.relu(self.fc1(features.flatten(1)))
        codes = self.fc2(hidden).view(-1, self.hypotheses, NUM_POINTS, 2)
        if self.confidence is None:
            return codes, None
        return codes, self.confidence(hidden) * self.confidence_gain

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        codes, confidence = self.readings(features)
        if confidence is None:
            return codes[:, 0]
        chosen = confidence.argmax(dim=1)[:, None, None, None].expand(-1, 1, NUM_POINTS, 2)
        return codes.gather(1, chosen)[:, 0]

    @torch.no_grad()
    def start_from_one_reading(self, weight: torch.Tensor, bias: torch.Tensor, seed: int = 0) -> None:
        """Every reading starts as the last layer (``weight`` (14, hidden), ``bias`` (14,)) of a
        one-reading head, moved apart by noise of 5% of the weights' spread: identical
        readings would tie for every target, and the winner-takes-all loss could never part them."""
        generator = torch.Generator().manual_seed(seed)
        noise = torch.randn(self.fc2.weight.shape, generator=generator) * (0.05 * float(weight.std()))
        self.fc2.weight.copy_(weight.repeat(self.hypotheses, 1) + noise.to(weight))
        self.fc2.bias.copy_(bias.repeat(self.hypotheses))


def rotation_from_6d(six: torch.Tensor) -> torch.Tensor:
    """Rotations (N, 3, 3) whose first two columns are the Gram–Schmidt orthonormalisation of
    the two 3-vectors in ``six`` (N, 6) (Zhou et al., 2019: continuous, unlike quaternions)."""
    first = F.normalize(six[:, :3], dim=1)
    second = six[:, 3:]
    second = F.normalize(second - (first * second).sum(dim=1, keepdim=True) * first, dim=1)
    return torch.stack([first, second, torch.cross(first, second, dim=1)], dim=2)


class FramePointHead(nn.Module):
    """The perceptron of :class:`ControlPointHead` (the same layers, so it starts from its
    first layer's weights) predicting a corner instead of 7 free points: pooled RoI features
    (N, C, 7, 7) → codes (N, 7, 2) = apex, apex + D a_k, apex − D a_k, with a_k the (x, y) of
    the k-th column of a rotation and D = diag(exp(log scales))."""

    pool_scale = 1.0  # features pooled over the box itself
    hypotheses = 1  # readings per RoI (only ControlPointHead reads several)
    # It starts as a cube's corner seen along its diagonal (all three arms equally long, 120°
    # apart) with arms about a third of the box (boxes hold the 7 points plus a margin).
    initial_scale = 0.4

    def __init__(self, in_features: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, 2 + 6 + 2)  # apex, rotation (6D), log scale of x and y
        nn.init.normal_(self.fc2.weight, std=0.001)
        with torch.no_grad():
            self.fc2.bias.zero_()
            diagonal_view = [2**-0.5, 6**-0.5, 3**-0.5, -(2**-0.5), 6**-0.5, 3**-0.5]
            self.fc2.bias[2:8] = torch.tensor(diagonal_view)
            self.fc2.bias[8:] = float(np.log(self.initial_scale))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        out = self.fc2(F.relu(self.fc1(features.flatten(1))))
        apex = out[:, None, :2]  # (N, 1, 2)
        axes = rotation_from_6d(out[:, 2:8])[:, :2, :].transpose(1, 2)  # (N, 3, 2): (x, y) of a1, a2, a3
        arms = axes * out[:, None, 8:].exp()
        return torch.cat([apex, apex + arms, apex - arms], dim=1)


class HeatmapPointHead(nn.Module):
    """Pooled RoI features (N, C, S, S) → codes (N, 7, 2) by the soft-argmax of 7 heatmaps
    (N, 7, 2S, 2S)."""

    pool_scale = 1.5  # features pooled over the box grown this much; codes of the grown box
    hypotheses = 1  # readings per RoI (only ControlPointHead reads several)

    def __init__(self, in_channels: int, channels: int = 64) -> None:
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(in_channels, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.ConvTranspose2d(channels, channels, 4, stride=2, padding=1),
            nn.ReLU(inplace=True),
        )
        self.logits = nn.Conv2d(channels, NUM_POINTS, 1)
        nn.init.normal_(self.logits.weight, std=0.001)
        nn.init.zeros_(self.logits.bias)

    def heatmaps(self, features: torch.Tensor) -> torch.Tensor:
        """Logits (N, 7, H, W)."""
        return self.logits(self.convs(features))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        logits = self.heatmaps(features)
        n, k, height, width = logits.shape
        weights = logits.flatten(2).softmax(dim=2).view(n, k, height, width)
        # Cell centres in the pooled box's coordinates, -0.5 .. 0.5 across it.
        xs = (torch.arange(width, device=logits.device, dtype=logits.dtype) + 0.5) / width - 0.5
        ys = (torch.arange(height, device=logits.device, dtype=logits.dtype) + 0.5) / height - 0.5
        x = (weights.sum(dim=2) * xs).sum(dim=2)
        y = (weights.sum(dim=3) * ys).sum(dim=2)
        return torch.stack([x, y], dim=2)


class CornerRoIHeads(RoIHeads):
    """torchvision's RoI heads plus the control-point branch."""

    def __init__(
        self,
        *args,
        point_roi_pool: nn.Module,
        point_head: nn.Module,
        point_rois_per_image: int,
        label_orders: tuple[np.ndarray, ...] = PERMUTATIONS,
        point_roi_source: str = "proposals",
        hard_corner_weight: float = 1.0,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.point_roi_pool = point_roi_pool
        self.point_head = point_head
        self.point_rois_per_image = point_rois_per_image
        self.label_orders = label_orders
        self.point_roi_source = point_roi_source
        self.hard_corner_weight = hard_corner_weight

    def _pooled(self, features, boxes: list[torch.Tensor], image_shapes) -> torch.Tensor:
        scale = self.point_head.pool_scale
        pooled_boxes = [grow_boxes(b, scale) for b in boxes] if scale != 1.0 else boxes
        return self.point_roi_pool(features, pooled_boxes, image_shapes)

    def point_codes(self, features, boxes: list[torch.Tensor], image_shapes) -> torch.Tensor:
        """Codes (N, 7, 2) relative to ``boxes`` (concatenated over images)."""
        return self.point_head(self._pooled(features, boxes, image_shapes)) * self.point_head.pool_scale

    def point_loss(
        self,
        features,
        boxes: list[torch.Tensor],
        image_shapes,
        wanted: torch.Tensor,
        roi_weights: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The control-point loss of RoIs ``boxes`` whose targets are the codes ``wanted`` (N, 7, 2),
        each RoI's share weighted by ``roi_weights`` (N,) where given."""
        pooled = self._pooled(features, boxes, image_shapes)
        scale = self.point_head.pool_scale
        if self.point_head.hypotheses > 1:
            codes, confidence = self.point_head.readings(pooled)
            return multiple_choice_loss(codes * scale, confidence, wanted, self.label_orders, roi_weights)
        return control_point_loss(self.point_head(pooled) * scale, wanted, self.label_orders, roi_weights=roi_weights)

    def _hard_corner_weights(self, target: dict, corners: torch.Tensor) -> torch.Tensor:
        """Per RoI of the labelled corners ``corners`` (R,) of one image: ``hard_corner_weight``
        where the corner has at most ``HARD_CORNER_CONVEX_EDGES`` convex edges, else 1."""
        if "convex_edges" not in target:
            raise ValueError("hard_corner_weight needs targets with convex_edges (labels made since 2026-12-18)")
        hard = target["convex_edges"][corners] <= HARD_CORNER_CONVEX_EDGES
        return torch.where(hard, self.hard_corner_weight, 1.0).float()

    def forward(self, features, proposals, image_shapes, targets=None):
        if self.training:
            if targets is None:
                raise ValueError("training needs targets")
            proposals, matched_idxs, labels, regression_targets = self.select_training_samples(proposals, targets)
        box_features = self.box_head(self.box_roi_pool(features, proposals, image_shapes))
        class_logits, box_regression = self.box_predictor(box_features)

        if self.training:
            loss_classifier, loss_box_reg = fastrcnn_loss(class_logits, box_regression, labels, regression_targets)
            positive_boxes, positive_points, positive_weights = [], [], []
            for boxes, matched, label, target in zip(proposals, matched_idxs, labels, targets, strict=True):
                if self.point_roi_source == "labels":
                    boxes = jittered_boxes(target["boxes"], LABEL_BOX_JITTER, LABEL_BOX_COPIES)
                    labelled = torch.arange(len(target["boxes"]), device=boxes.device)
                    matched = labelled.repeat_interleave(LABEL_BOX_COPIES)
                    label = torch.ones(len(boxes), dtype=torch.int64, device=boxes.device)
                positive = torch.where(label > 0)[0]
                if len(positive) > self.point_rois_per_image:
                    keep = torch.randperm(len(positive), device=positive.device)[: self.point_rois_per_image]
                    positive = positive[keep]
                positive_boxes.append(boxes[positive])
                positive_points.append(target["control_points"][matched[positive]])
                if self.hard_corner_weight != 1.0:
                    positive_weights.append(self._hard_corner_weights(target, matched[positive]))
            wanted = encode_points(torch.cat(positive_points), torch.cat(positive_boxes))
            roi_weights = torch.cat(positive_weights) if positive_weights else None
            if len(wanted):
                loss_points = self.point_loss(features, positive_boxes, image_shapes, wanted, roi_weights)
            else:  # still a graph through the branch, so every rank's backward meets the same parameters
                loss_points = self.point_codes(features, positive_boxes, image_shapes).sum() * 0.0
            losses = {
                "loss_classifier": loss_classifier,
                "loss_box_reg": loss_box_reg,
                "loss_points": loss_points,
            }
            return [], losses

        boxes, scores, labels = self.postprocess_detections(class_logits, box_regression, proposals, image_shapes)
        codes = self.point_codes(features, boxes, image_shapes)
        # Shapes, not len(): an ONNX trace keeps shapes symbolic and would freeze a len().
        points = decode_points(codes, torch.cat(boxes)).split([b.shape[0] for b in boxes])
        result = [
            {"boxes": image_boxes, "scores": image_scores, "labels": image_labels, "control_points": image_points}
            for image_boxes, image_scores, image_labels, image_points in zip(boxes, scores, labels, points, strict=True)
        ]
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
    if config.point_hypotheses != 1 and config.point_head != "fc":
        raise ValueError(f"point_hypotheses > 1 needs the fc point head, not {config.point_head!r}")
    if config.point_head == "fc":
        pool, point_head = 7, ControlPointHead(config.fpn_channels * 49, config.point_hidden, config.point_hypotheses)
    elif config.point_head == "heatmap":
        pool, point_head = 14, HeatmapPointHead(config.fpn_channels)
    elif config.point_head == "frame":
        pool, point_head = 7, FramePointHead(config.fpn_channels * 49, config.point_hidden)
    else:
        raise ValueError(f"point_head must be one of {POINT_HEADS}, got {config.point_head!r}")
    if config.label_orders not in LABEL_ORDERS:
        raise ValueError(f"label_orders must be one of {tuple(LABEL_ORDERS)}, got {config.label_orders!r}")
    if config.point_roi_source not in POINT_ROI_SOURCES:
        raise ValueError(f"point_roi_source must be one of {POINT_ROI_SOURCES}, got {config.point_roi_source!r}")
    if not config.hard_corner_weight > 0:
        raise ValueError(f"hard_corner_weight must be > 0, got {config.hard_corner_weight}")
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
        point_roi_pool=MultiScaleRoIAlign(["0", "1", "2"], output_size=pool, sampling_ratio=2),
        point_head=point_head,
        point_rois_per_image=config.point_rois_per_image,
        label_orders=LABEL_ORDERS[config.label_orders],
        point_roi_source=config.point_roi_source,
        hard_corner_weight=config.hard_corner_weight,
    )
    model.transform = _NoResizeTransform(
        min_size=1, max_size=100000, image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225]
    )
    return model


def image_to_tensor(image: np.ndarray) -> torch.Tensor:
    """RGB uint8 (H, W, 3) → float tensor (3, H, W) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
