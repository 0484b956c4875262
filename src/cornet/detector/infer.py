"""Running a trained corner detector: ``Detector.detect(image) -> Detections``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torchvision

from cornet.detector.checkpoint import detector_config, load_model
from cornet.detector.model import DetectorConfig, decode_points, image_to_tensor
from cornet.errors import CornetError

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "assets" / "detector.pt"
# The paper's protocol trains on T-LESS 6, 19, 25, 27 and 28 alone; the default detector learnt
# from generated parts as well, so the protocol's table is reported with this one beside it.
PAPER_PROTOCOL_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("detector_tless5.pt")


@dataclass(frozen=True)
class Detections:
    """Corners detected in one image.

    Attributes:
        boxes: (N, 4) [x0, y0, x1, y1] pixels.
        scores: (N,) in [0, 1], sorted decreasing.
        points: (N, 7, 2) predicted control points, pixels, in the canonical ordering.
    """

    boxes: np.ndarray
    scores: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)

    def above(self, threshold: float) -> Detections:
        keep = self.scores >= threshold
        return Detections(self.boxes[keep], self.scores[keep], self.points[keep])

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 7, 2)))

    def to_json(self) -> dict:
        return {
            "detections": [
                {
                    "box": np.round(self.boxes[i], 2).tolist(),
                    "score": round(float(self.scores[i]), 5),
                    "control_points": np.round(self.points[i], 2).tolist(),
                }
                for i in range(len(self))
            ]
        }

    @staticmethod
    def from_json(data: dict, source: str = "detections JSON") -> Detections:
        try:
            items = data["detections"]
            if not items:
                return Detections.empty()
            boxes = np.array([d["box"] for d in items], float).reshape(-1, 4)
            scores = np.array([d.get("score", 1.0) for d in items], float)
            points = np.array([d["control_points"] for d in items], float).reshape(-1, 7, 2)
        except (KeyError, TypeError, ValueError) as error:
            raise CornetError(
                f"{source}: malformed detections ({error}); expected "
                f'{{"detections": [{{"box": [4], "score", "control_points": [7 x 2]}}]}}'
            ) from None
        return Detections(boxes, scores, points)


RUNTIMES = ("torch", "onnx")


def parse_scales(text: str | tuple[float, ...] | list[float]) -> tuple[float, ...]:
    """Image scales of the detection pyramid, e.g. ``"1,0.5"`` -> (1.0, 0.5): each in (0, 4],
    no repeats."""
    try:
        scales = tuple(float(v) for v in (text.split(",") if isinstance(text, str) else text))
    except ValueError:
        raise CornetError(f"--scales: a comma-separated list of numbers, e.g. 1,0.5; got {text!r}") from None
    if not scales or any(not (0.0 < v <= 4.0) for v in scales) or len(set(scales)) != len(scales):
        raise CornetError(f"--scales: distinct factors in (0, 4], e.g. 1,0.5; got {text!r}")
    return scales


def resize_image(image: np.ndarray, scale: float) -> np.ndarray:
    """(H, W, 3) -> (round(H·s), round(W·s), 3): area averaging down, so no aliasing reads as
    corners; bilinear up."""
    h, w = image.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)


def merge_scales(found: list[tuple[float, Detections]], iou: float, limit: int) -> Detections:
    """Detections of one image at several scales, each given in its resized image's pixels,
    as one set in the full image's pixels: a corner found at two scales is kept once, at its
    best score (box NMS at ``iou``), the ``limit`` best-scored kept.

    Pixel centres lie at integer coordinates (OpenCV's convention) and the resize maps the
    image's outer edge to the outer edge, so x = (x_s + 0.5) / s - 0.5.
    """
    boxes = np.concatenate([(d.boxes + 0.5) / s - 0.5 for s, d in found]).reshape(-1, 4)
    scores = np.concatenate([d.scores for _, d in found])
    points = np.concatenate([(d.points + 0.5) / s - 0.5 for s, d in found]).reshape(-1, 7, 2)
    if len(found) > 1 and len(scores):
        keep = torchvision.ops.nms(torch.as_tensor(boxes, dtype=torch.float32),
                                   torch.as_tensor(scores, dtype=torch.float32), iou).numpy()  # fmt: skip
    else:
        keep = np.arange(len(scores))
    keep = keep[np.argsort(-scores[keep], kind="stable")][:limit]
    return Detections(boxes[keep], scores[keep], points[keep])


class Detector:
    """A corner detector loaded from a checkpoint (default: the one shipped with cornet).

    ``runtime="onnx"`` runs the detector's ONNX graph with onnxruntime (``cornet[onnx]``):
    ``checkpoint`` may then be an ``.onnx`` file from ``cornet export --onnx``, or a ``.pt``
    checkpoint, exported once into the user's cache. The graph holds the NMS threshold of
    its export.

    ``refiner``: a point refiner's checkpoint (``cornet train-refiner``); each detection's
    control points are then read again from a patch centred on its apex and averaged with
    the detector's own (``cornet.detector.refiner``).

    ``scales``: the image pyramid. The detector reads corners of one range of sizes best
    (arms of 15–35 px, those of its training images); each image is also detected resized by
    every factor given (0.5: near parts read at half size; 2: far ones at twice) and the
    detections merged in the full image's pixels (:func:`merge_scales`).
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        device: str = "cpu",
        score_threshold: float = 0.3,
        nms_threshold: float = DetectorConfig.nms_threshold,
        runtime: str = "torch",
        refiner: str | Path | None = None,
        scales: tuple[float, ...] = (1.0,),
    ):
        self.scales = parse_scales(scales)
        self.nms_threshold = nms_threshold
        path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        if runtime not in RUNTIMES:
            raise CornetError(f"runtime must be one of {RUNTIMES}, got {runtime!r}")
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise CornetError("--device cuda: no CUDA device is available here")
        if runtime == "onnx":
            from cornet.detector.onnx_graph import OnnxDetectorModel, cached_export

            if device != "cpu":
                raise CornetError(f"the ONNX runtime runs on the CPU here, not {device}")
            if nms_threshold != DetectorConfig.nms_threshold:
                raise CornetError("the ONNX graph holds the NMS threshold of its export; use the torch runtime")
            self.model = OnnxDetectorModel(path if path.suffix == ".onnx" else cached_export(path))
            self.spacing = self.model.spacing
            self.label_orders = self.model.label_orders
        else:
            if path.suffix == ".onnx":
                raise CornetError(f"{path}: an ONNX graph; run it with --runtime onnx")
            self.model, payload = load_model(path, device, nms_threshold)
            self.spacing = float(payload["spacing"])
            self.label_orders = detector_config(payload).label_orders
        self.device = device
        self.runtime = runtime
        self.checkpoint = path
        self.score_threshold = score_threshold
        self.refiner = None
        if refiner:
            from cornet.detector.checkpoint import load_refiner

            self.refiner, refiner_payload = load_refiner(refiner, device)
            if float(refiner_payload["spacing"]) != self.spacing:
                raise CornetError(
                    f"{refiner}: a refiner for control points {refiner_payload['spacing']} mm apart, "
                    f"the detector's are {self.spacing} mm apart"
                )
            if self.refiner.config.label_orders != self.label_orders:
                raise CornetError(
                    f"{refiner}: trained on {self.refiner.config.label_orders} label orders, "
                    f"the detector on {self.label_orders}"
                )

    def detect_batch(self, images: list[np.ndarray]) -> list[Detections]:
        """Detect corners in RGB uint8 images (H, W, 3), one forward pass for all at each of the
        detector's scales, merged."""
        for k, image in enumerate(images):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise CornetError(f"image {k}: expected RGB uint8 (H, W, 3), got {image.dtype} {image.shape}")
        if self.scales == (1.0,):
            return self._detect_once(images)
        per_scale = [
            (s, self._detect_once(images if s == 1.0 else [resize_image(image, s) for image in images]))
            for s in self.scales
        ]
        limit = DetectorConfig.detections_per_image
        return [
            merge_scales([(s, found[k]) for s, found in per_scale], self.nms_threshold, limit)
            for k in range(len(images))
        ]

    @torch.no_grad()
    def _detect_once(self, images: list[np.ndarray]) -> list[Detections]:
        tensors = [image_to_tensor(image).to(self.device) for image in images]
        outputs = self.model(tensors)
        results = []
        for image, out in zip(images, outputs, strict=True):
            scores = out["scores"].float().cpu().numpy()
            order = np.argsort(-scores, kind="stable")
            detections = Detections(
                out["boxes"].float().cpu().numpy()[order],
                scores[order],
                out["control_points"].float().cpu().numpy()[order],
            )
            detections = detections.above(self.score_threshold)
            if self.refiner is not None:
                detections = Detections(detections.boxes, detections.scores,
                                        self.refiner.refine(image, detections.points))  # fmt: skip
            results.append(detections)
        return results

    def detect(self, image: np.ndarray) -> Detections:
        return self.detect_batch([image])[0]

    @torch.no_grad()
    def points_in_boxes(self, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """The control-point branch alone on given boxes (N, 4) [x0, y0, x1, y1] of an RGB uint8
        image: points (N, 7, 2), pixels. What the branch makes of a box, whatever the box head
        would have proposed (``bench/point_branch.py`` gives it the labels' boxes)."""
        if self.runtime != "torch":
            raise CornetError("points_in_boxes needs the torch runtime: the ONNX graph takes no boxes")
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise CornetError(f"expected an RGB uint8 image (H, W, 3), got {image.dtype} {image.shape}")
        boxes = torch.as_tensor(np.asarray(boxes, np.float32).reshape(-1, 4), device=self.device)
        batch, _ = self.model.transform([image_to_tensor(image).to(self.device)])
        features = self.model.backbone(batch.tensors)
        codes = self.model.roi_heads.point_codes(features, [boxes], batch.image_sizes)
        return decode_points(codes, boxes).float().cpu().numpy()
