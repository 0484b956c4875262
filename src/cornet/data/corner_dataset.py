"""Torch datasets of corner labels from synthetic BOP datasets (scene_corners.json).

Training samples are random crops with photometric augmentation (colour jitter, blur,
noise, JPEG), drawn from ``numpy.random.default_rng([seed, epoch, index])`` so a resumed
run sees the same images in the same order and state.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from cornet.detector.refiner import extract_patches, patch_transforms, patches_to_tensor, points_to_codes
from cornet.io import InputError, read_image, read_json

SCENE_CORNERS_FORMAT = "cornet-scene-corners/1"
MIN_SEPARATION = 0.35


@dataclass(frozen=True)
class CornerSample:
    """One image's corners: boxes (N, 4) [x0, y0, x1, y1], points (N, 7, 2), obj ids (N,),
    visible fractions (N,), each one's index among its model's corners (N,) and the count of
    its convex edges (N,; 0–3); the last two None where the labels do not tell them."""

    rgb_path: Path
    boxes: np.ndarray
    points: np.ndarray
    obj_ids: np.ndarray
    visible: np.ndarray
    corner_ids: np.ndarray | None = None
    convex_edges: np.ndarray | None = None


def separate(corners: list[dict], min_separation: float) -> list[dict]:
    """Keep one of the positive corners whose apexes nearly coincide in the image.

    Corners closer than ``min_separation`` × their projected spacing (a step beside an edge,
    the two ends of a short bevel) look like one corner: labelling both would give the same
    image patch two different targets. The most visible one is kept.
    """
    if min_separation <= 0 or len(corners) < 2:
        return corners
    points = np.array([np.reshape(c["keypoints"], (7, 3))[:, :2] for c in corners])
    size = np.linalg.norm(points[:, 1:] - points[:, :1], axis=2).mean(axis=1)
    order = sorted(range(len(corners)), key=lambda i: -corners[i]["visible_fraction"])
    kept: list[int] = []
    for i in order:
        if all(np.linalg.norm(points[i, 0] - points[k, 0]) >= min_separation * min(size[i], size[k]) for k in kept):
            kept.append(i)
    return [corners[i] for i in sorted(kept)]


def read_corner_samples(
    root: str | Path, split: str = "train_synth", min_separation: float = MIN_SEPARATION
) -> tuple[list[CornerSample], float]:
    """All images with their positive corners (see :func:`separate`); returns (samples,
    control-point spacing)."""
    root = Path(root)
    split_dir = root / split
    if not split_dir.is_dir():
        raise InputError(f"{root}: no split folder {split!r}; make one with `cornet synth --out {root}`")
    samples, spacing = [], None
    scenes = sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())
    for scene in scenes:
        if not (scene / "scene_gt.json").exists():
            continue  # incomplete scene of a stopped synth run
        path = scene / "scene_corners.json"
        if not path.exists():
            raise InputError(f"{scene}: no scene_corners.json; the dataset was made without corner labels")
        data = read_json(path)
        if data.get("format") != SCENE_CORNERS_FORMAT:
            raise InputError(f"{path}: not a {SCENE_CORNERS_FORMAT} file")
        if spacing is not None and data["spacing"] != spacing:
            raise InputError(f"{path}: spacing {data['spacing']} differs from {spacing} in other scenes")
        spacing = float(data["spacing"])
        for im_id, corners in sorted(data["images"].items(), key=lambda kv: int(kv[0])):
            positives = separate([c for c in corners if c["positive"]], min_separation)
            rgb = next(
                (
                    scene / "rgb" / f"{int(im_id):06d}{e}"
                    for e in (".jpg", ".png")
                    if (scene / "rgb" / f"{int(im_id):06d}{e}").exists()
                ),
                None,
            )
            if rgb is None:
                raise InputError(f"{scene}: image {im_id} has no file in rgb/")
            boxes = np.array(
                [
                    [c["bbox"][0], c["bbox"][1], c["bbox"][0] + c["bbox"][2], c["bbox"][1] + c["bbox"][3]]
                    for c in positives
                ],
                np.float32,
            ).reshape(-1, 4)
            points = np.array([np.reshape(c["keypoints"], (7, 3))[:, :2] for c in positives], np.float32).reshape(
                -1, 7, 2
            )
            obj_ids = np.array([c["obj_id"] for c in positives], np.int64)
            visible = np.array([c["visible_fraction"] for c in positives], np.float32)
            corner_ids = np.array([c["corner_id"] for c in positives], np.int64)
            convex_edges = (
                np.array([c["convex_edges"] for c in positives], np.int64)
                if all("convex_edges" in c for c in positives)
                else None  # a dataset made before the labels told them
            )
            samples.append(CornerSample(rgb, boxes, points, obj_ids, visible, corner_ids, convex_edges))
    if not samples:
        raise InputError(f"{split_dir}: no complete scene with corner labels")
    return samples, float(spacing)


def read_training_samples(roots: str | Path | tuple[str | Path, ...]) -> tuple[list[CornerSample], float]:
    """The samples of one or several datasets, in the order given (a mix of looks, e.g. plain and
    ``--photo`` scenes, trains on both); returns (samples, their common control-point spacing)."""
    roots = (roots,) if isinstance(roots, (str, Path)) else tuple(roots)
    if not roots:
        raise InputError("no training dataset given")
    samples, spacing = read_corner_samples(roots[0])
    for root in roots[1:]:
        more, other = read_corner_samples(root)
        if other != spacing:
            raise InputError(
                f"{root}: spacing {other} mm differs from {roots[0]}'s {spacing} mm; mix datasets of one spacing"
            )
        samples.extend(more)
    return samples, spacing


def augment_photometric(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour jitter, blur, sensor noise and JPEG artefacts (RGB uint8 in and out)."""
    out = image.astype(np.float32)
    out = out * rng.uniform(0.6, 1.4) + rng.uniform(-30, 30)  # contrast, brightness
    grey = out.mean(axis=2, keepdims=True)
    out = grey + (out - grey) * rng.uniform(0.5, 1.5)  # saturation
    out *= rng.uniform(0.85, 1.15, 3)  # white balance
    if rng.random() < 0.5:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.3, 1.5)))
    if rng.random() < 0.6:
        out += rng.normal(0, rng.uniform(1, 8), out.shape)
    out = np.clip(out, 0, 255).astype(np.uint8)
    if rng.random() < 0.5:
        ok, buffer = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 95))])
        if ok:
            out = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    return out


def crop_corners(
    boxes: np.ndarray,
    points: np.ndarray,
    x0: int,
    y0: int,
    width: int,
    height: int,
    keep_fraction: float = 0.6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corners seen in a crop: apex inside and most of the box inside; their boxes and points,
    shifted, and which of the corners they are (N,) bool."""
    shift = np.array([x0, y0], np.float32)
    boxes = boxes - np.tile(shift, 2)
    points = points - shift
    clipped = boxes.copy()
    clipped[:, 0::2] = clipped[:, 0::2].clip(0, width)
    clipped[:, 1::2] = clipped[:, 1::2].clip(0, height)
    area = lambda b: (b[:, 2] - b[:, 0]).clip(0) * (b[:, 3] - b[:, 1]).clip(0)  # noqa: E731
    apex = points[:, 0] if len(points) else np.zeros((0, 2), np.float32)
    inside = (apex[:, 0] >= 0) & (apex[:, 0] < width) & (apex[:, 1] >= 0) & (apex[:, 1] < height)
    keep = inside & (area(clipped) >= keep_fraction * np.maximum(area(boxes), 1e-6))
    return clipped[keep], points[keep], keep


class CornerTrainingSet(Dataset):
    """Random crops of ``crop`` (w, h) with augmentation; targets as torchvision expects."""

    def __init__(
        self,
        samples: list[CornerSample],
        crop: tuple[int, int] = (448, 448),
        seed: int = 0,
        augment: bool = True,
    ):
        self.samples = samples
        self.crop = crop
        self.seed = seed
        self.augment = augment
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int):
        sample = self.samples[index]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        image = read_image(sample.rgb_path)
        height, width = image.shape[:2]
        crop_w, crop_h = min(self.crop[0], width), min(self.crop[1], height)
        x0 = int(rng.integers(0, width - crop_w + 1))
        y0 = int(rng.integers(0, height - crop_h + 1))
        image = image[y0 : y0 + crop_h, x0 : x0 + crop_w]
        boxes, points, kept = crop_corners(sample.boxes, sample.points, x0, y0, crop_w, crop_h)
        if self.augment:
            image = augment_photometric(image, rng)
        tensor = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
        target = {
            "boxes": torch.from_numpy(boxes).float().reshape(-1, 4),
            "labels": torch.ones(len(boxes), dtype=torch.int64),
            "control_points": torch.from_numpy(points).float().reshape(-1, 7, 2),
        }
        if sample.convex_edges is not None:
            target["convex_edges"] = torch.from_numpy(sample.convex_edges[kept]).long()
        return tensor, target


def collate(batch):
    images, targets = zip(*batch, strict=True)
    return list(images), list(targets)


class PatchTrainingSet(Dataset):
    """Apex-centred patches for ``cornet.detector.refiner``: item ``index`` is up to
    ``per_image`` labelled corners of image ``index``, each as a ``size``-pixel patch centred
    on its apex moved by Gaussian noise of ``apex_jitter_px`` (the detector's apex error),
    turned by a uniform angle (which turns its labels with it), after photometric
    augmentation of the whole image. Returns (patches (K, S, S, 3) uint8, codes (K, 7, 2)).
    """

    def __init__(
        self,
        samples: list[CornerSample],
        size: int = 96,
        per_image: int = 12,
        apex_jitter_px: float = 3.0,
        seed: int = 0,
        augment: bool = True,
    ):
        self.samples = samples
        self.size = size
        self.per_image = per_image
        self.apex_jitter_px = apex_jitter_px
        self.seed = seed
        self.augment = augment
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        sample = self.samples[index]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        if len(sample.points) == 0:
            return np.zeros((0, self.size, self.size, 3), np.uint8), np.zeros((0, 7, 2), np.float32)
        image = read_image(sample.rgb_path)
        if self.augment:
            image = augment_photometric(image, rng)
        chosen = rng.choice(len(sample.points), min(self.per_image, len(sample.points)), replace=False)
        points = sample.points[chosen].astype(np.float64)
        centres = points[:, 0] + rng.normal(0.0, self.apex_jitter_px, (len(chosen), 2))
        angles = rng.uniform(0.0, 2 * np.pi, len(chosen)) if self.augment else np.zeros(len(chosen))
        transforms = patch_transforms(centres, angles, self.size)
        codes = points_to_codes(points, transforms, self.size).astype(np.float32)
        return extract_patches(image, transforms, self.size), codes


def collate_patches(batch):
    """Items of :class:`PatchTrainingSet` → (patches (N, 3, S, S) normalised, codes (N, 7, 2))."""
    patches = np.concatenate([p for p, _ in batch])
    codes = np.concatenate([c for _, c in batch])
    return patches_to_tensor(patches), torch.from_numpy(codes)
