"""A second stage for the control points: a network of its own on full-resolution image
patches centred on each detected apex (as Crivellaro et al., 2018, predicted the 7 points).

The detector's point branch reads a corner from pooled features at stride 8 and finds its
apex to ~4 px but its arms' directions to ~16° (``bench/point_branch.py``): on the labels'
own boxes it is still 13 px off, and heads trained on its frozen features stop there. A
patch is cheap to learn from (dozens per rendered image, each turned freely in the image
plane, which turns its labels with it), so a CPU-hour gives the refiner far more corners
than the detector sees.

A patch is ``size`` × ``size`` pixels of the image, turned by an angle about its centre
(an affine map ``A`` (2, 3) from image to patch pixels); the refiner predicts the 7 points
in *codes*: patch pixels relative to the patch centre, divided by half the size.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cornet.corners import LABEL_ORDERS
from cornet.detector.metrics import order_errors
from cornet.detector.model import NUM_POINTS

# The refined points are this share of the detector's own reading and the rest the
# refiner's: two networks that err differently. On 30 images of the unseen objects after the
# shipped detector (docs/detector_directions.md), a 2000-step refiner alone 12.7 / 21.4 px
# (median / p90), the detector alone 11.7 / 23.7, their mean 11.5 / 21.8 with the arms'
# directions 16.1° / 93.3° off against 17.0° / 93.0° and 17.8° / 103.0°.
DETECTOR_SHARE = 0.5

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32) * 255
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32) * 255


@dataclass(frozen=True)
class RefinerConfig:
    """The architecture; stored in every refiner checkpoint."""

    patch: int = 96  # pixels; a corner's arms at 0.5–1 m span 20–50 px about its apex
    hidden: int = 512
    label_orders: str = "cyclic"
    head: str = "fc"  # "fc": two fully connected layers; "heatmap": one map per point (soft-argmax)


REFINER_HEADS = ("fc", "heatmap")


def patch_transforms(centres: np.ndarray, angles: np.ndarray, size: int) -> np.ndarray:
    """Affine maps (N, 2, 3) from image pixels to the pixels of ``size``-pixel patches centred
    on ``centres`` (N, 2) and turned by ``angles`` (N,) radians (counter-clockwise as seen)."""
    cos, sin = np.cos(angles), np.sin(angles)
    # Image y points down, so a turn seen counter-clockwise is [[c, s], [-s, c]] in pixels.
    rotation = np.stack([np.stack([cos, sin], axis=-1), np.stack([-sin, cos], axis=-1)], axis=-2)  # (N, 2, 2)
    offset = size / 2 - np.einsum("nij,nj->ni", rotation, np.asarray(centres, np.float64))
    return np.concatenate([rotation, offset[..., None]], axis=2)


def apply_transforms(transforms: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, K, 2) mapped by affine maps (N, 2, 3)."""
    return np.einsum("nij,nkj->nki", transforms[:, :, :2], points) + transforms[:, None, :, 2]


def invert_transforms(transforms: np.ndarray) -> np.ndarray:
    """The inverse affine maps (N, 2, 3)."""
    inverse = np.linalg.inv(transforms[:, :, :2])
    return np.concatenate([inverse, -np.einsum("nij,nj->ni", inverse, transforms[:, :, 2])[..., None]], axis=2)


def extract_patches(image: np.ndarray, transforms: np.ndarray, size: int) -> np.ndarray:
    """Patches (N, size, size, 3) uint8 of an RGB image under affine maps (N, 2, 3); pixels
    beyond the image mirror it (a corner near the border keeps plausible surroundings)."""
    out = np.empty((len(transforms), size, size, 3), np.uint8)
    for k, transform in enumerate(transforms):
        out[k] = cv2.warpAffine(image, transform, (size, size), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REFLECT_101)  # fmt: skip
    return out


def patches_to_tensor(patches: np.ndarray) -> torch.Tensor:
    """RGB uint8 patches (N, S, S, 3) → normalised float tensor (N, 3, S, S)."""
    normalised = (patches.astype(np.float32) - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(normalised).permute(0, 3, 1, 2).contiguous()


def points_to_codes(points: np.ndarray, transforms: np.ndarray, size: int) -> np.ndarray:
    """Image points (N, 7, 2) → codes (N, 7, 2) of their patches."""
    return (apply_transforms(transforms, points) - size / 2) / (size / 2)


def codes_to_points(codes: np.ndarray, transforms: np.ndarray, size: int) -> np.ndarray:
    """Inverse of :func:`points_to_codes`."""
    return apply_transforms(invert_transforms(transforms), codes * (size / 2) + size / 2)


class PointRefiner(nn.Module):
    """Patches (N, 3, S, S) → codes (N, 7, 2) from EfficientNet-Lite0's first stages (ImageNet
    weights from the PyPI wheel, batch norms frozen), by one of two heads:

    - ``fc``: the maps of strides 8 and 16 (the first brought to 16 by a convolution),
      flattened into two fully connected layers;
    - ``heatmap``: the maps of strides 4, 8 and 16 merged coarse to fine (upsampled and
      added, as a feature pyramid does) into one map per control point at stride 4, each
      point the expectation of its map's softmax (soft-argmax, sub-pixel): translation
      equivariant, where flattened features must learn every position anew.
    """

    def __init__(self, config: RefinerConfig = RefinerConfig(), pretrained: bool = True) -> None:
        super().__init__()
        import timm
        from timm.layers import freeze_batch_norm_2d

        from cornet.detector.backbone import efficientnet_lite0_imagenet_state

        if config.patch % 16:
            raise ValueError(f"the patch size must be a multiple of 16, got {config.patch}")
        if config.head not in REFINER_HEADS:
            raise ValueError(f"the refiner's head must be one of {REFINER_HEADS}, got {config.head!r}")
        levels = (2, 3) if config.head == "fc" else (1, 2, 3)
        body = timm.create_model("efficientnet_lite0", pretrained=False, features_only=True, out_indices=levels)
        if pretrained:
            body.load_state_dict(efficientnet_lite0_imagenet_state(), strict=False)
        self.body = freeze_batch_norm_2d(body)
        channels = self.body.feature_info.channels()
        if config.head == "fc":
            self.down = nn.Conv2d(channels[0], 64, 3, stride=2, padding=1)
            cells = (config.patch // 16) ** 2
            self.fc1 = nn.Linear((64 + channels[1]) * cells, config.hidden)
            self.fc2 = nn.Linear(config.hidden, 2 * NUM_POINTS)
            nn.init.normal_(self.fc2.weight, std=0.001)
            nn.init.zeros_(self.fc2.bias)
        else:
            width = 64
            self.lateral = nn.ModuleList(nn.Conv2d(c, width, 1) for c in channels)
            self.smooth = nn.ModuleList(nn.Conv2d(width, width, 3, padding=1) for _ in channels)
            self.maps = nn.Conv2d(width, NUM_POINTS, 3, padding=1)
            # Each map cell's centre in codes (patch pixels from the centre / half the size):
            # cell j covers patch pixels 4j … 4j + 3.
            half = config.patch / 2
            centres = (torch.arange(config.patch // 4, dtype=torch.float32) * 4 + 1.5 - half) / half
            self.register_buffer("cell_codes", centres, persistent=False)
        self.config = config

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        if self.config.head == "fc":
            fine, coarse = self.body(patches)
            features = torch.cat([F.relu(self.down(fine)), coarse], dim=1)
            return self.fc2(F.relu(self.fc1(features.flatten(1)))).view(-1, NUM_POINTS, 2)
        levels = self.body(patches)
        merged = None
        for level in range(len(levels) - 1, -1, -1):  # coarse to fine
            lateral = self.lateral[level](levels[level])
            if merged is not None:
                lateral = lateral + F.interpolate(merged, size=lateral.shape[-2:], mode="bilinear", align_corners=False)
            merged = F.relu(self.smooth[level](lateral))
        return soft_argmax(self.maps(merged), self.cell_codes)

    @torch.no_grad()
    def refine(
        self, image: np.ndarray, points: np.ndarray, batch: int = 64, detector_share: float = DETECTOR_SHARE
    ) -> np.ndarray:
        """New control points (N, 7, 2) for detections ``points`` (N, 7, 2) of an RGB uint8
        image: each read from an upright patch centred on the detection's apex, and mixed with
        the detection's own (:func:`mix_readings`; ``detector_share`` 0: the refiner's alone)."""
        if len(points) == 0:
            return np.zeros((0, NUM_POINTS, 2))
        size = self.config.patch
        transforms = patch_transforms(points[:, 0], np.zeros(len(points)), size)
        device = next(self.parameters()).device
        codes = []
        for start in range(0, len(points), batch):
            chunk = extract_patches(image, transforms[start : start + batch], size)
            codes.append(self(patches_to_tensor(chunk).to(device)).float().cpu().numpy())
        refined = codes_to_points(np.concatenate(codes).astype(np.float64), transforms, size)
        return mix_readings(points, refined, detector_share, LABEL_ORDERS[self.config.label_orders])


def soft_argmax(logits: torch.Tensor, cell_codes: torch.Tensor) -> torch.Tensor:
    """Maps (N, P, h, w) → points (N, P, 2): the expectation of each map's softmax over its
    cells, whose centres along x and along y are the first w and h of ``cell_codes`` (K,)."""
    n, points, h, w = logits.shape
    weights = F.softmax(logits.flatten(2), dim=2).view(n, points, h, w)
    x = (weights.sum(dim=2) * cell_codes[:w]).sum(dim=2)
    y = (weights.sum(dim=3) * cell_codes[:h]).sum(dim=2)
    return torch.stack([x, y], dim=2)


def mix_readings(detected: np.ndarray, refined: np.ndarray, detector_share: float, orders) -> np.ndarray:
    """``detector_share`` · detected + (1 − share) · refined, for control points (N, 7, 2) of
    the same detections; each refined corner first relabelled by the order of ``orders``
    nearest its detected one, since each network labels a corner by an order of its own."""
    if detector_share == 0.0:
        return refined
    nearest = np.stack(orders)[np.argmin(order_errors(refined, detected, orders), axis=1)]  # (N, 7)
    aligned = np.take_along_axis(refined, nearest[..., None], axis=1)
    return detector_share * detected + (1.0 - detector_share) * aligned
