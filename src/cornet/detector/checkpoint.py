"""Checkpoints of the detector and of the point refiner: weights, architecture, control-point
spacing, version.

Files are plain ``torch.save`` dicts of tensors, numbers and strings, read back with
``torch.load(weights_only=True)``: nothing in them is unpickled as code.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import torch

from cornet import __version__
from cornet.detector.model import DetectorConfig, build_model
from cornet.detector.refiner import PointRefiner, RefinerConfig
from cornet.errors import CornetError
from cornet.io import write_bytes

CHECKPOINT_FORMAT = "cornet-detector/1"
REFINER_FORMAT = "cornet-refiner/1"


class CheckpointError(CornetError, ValueError):
    """A checkpoint file that is missing, corrupt, or from another cornet format."""


def save_checkpoint(
    path: str | Path,
    model: torch.nn.Module,
    config: DetectorConfig,
    spacing: float,
    input_size: tuple[int, int],
    half: bool = False,
    **extra,
) -> Path:
    """Write a checkpoint atomically. ``extra`` holds training state (optimizer, step, ...)."""
    return _write(path, CHECKPOINT_FORMAT, model, config, spacing, half, input_size=list(input_size), **extra)


def _write(path, format_name: str, model: torch.nn.Module, config, spacing: float, half: bool, **extra) -> Path:
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    payload = {
        "format": format_name,
        "cornet_version": __version__,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()},
        "spacing": float(spacing),
        "model": state,
        **extra,
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return write_bytes(path, buffer.getvalue())


def _load_failure(error: Exception) -> str:
    """What torch's refusal to load a file says of the file: its first sentence, or for a file
    that holds more than weights, the unpickler's own reason. Not torch's advice to load with
    ``weights_only=False``, which would run whatever code the file holds."""
    text = str(error)
    marker = "WeightsUnpickler error:"
    if marker in text:
        reason = next((line.strip() for line in text.split(marker, 1)[1].splitlines() if line.strip()), "")
        return f"it holds more than weights, or was not written by torch.save: {reason.split('. ')[0].rstrip('.')}"
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    return f"{type(error).__name__}: {first.split('. ')[0].rstrip('.')}"


def read_checkpoint(path: str | Path, map_location: str = "cpu", expected: str = CHECKPOINT_FORMAT) -> dict:
    """The checkpoint's dict, checked for format (``expected``); raises CheckpointError with the reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch raises several types for truncated or foreign files
        raise CheckpointError(f"{path}: not a readable checkpoint ({_load_failure(error)})") from None
    if not isinstance(payload, dict) or "format" not in payload:
        raise CheckpointError(f"{path}: not a cornet checkpoint (no format field)")
    if payload["format"] != expected:
        raise CheckpointError(
            f"{path}: checkpoint format {payload['format']!r} (cornet {payload.get('cornet_version', '?')}); "
            f"this cornet {__version__} reads {expected!r} here"
        )
    return payload


def _config(payload: dict, kind):
    fields = {f.name for f in dataclasses.fields(kind)}
    raw = payload["config"]
    unknown = set(raw) - fields
    if unknown:
        raise CheckpointError(f"checkpoint has unknown architecture fields {sorted(unknown)}")
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})


def detector_config(payload: dict) -> DetectorConfig:
    return _config(payload, DetectorConfig)


def save_refiner(path: str | Path, model: PointRefiner, spacing: float, half: bool = False, **extra) -> Path:
    """Write a point refiner's checkpoint atomically; ``extra`` holds training state."""
    return _write(path, REFINER_FORMAT, model, model.config, spacing, half, **extra)


def load_refiner(path: str | Path, device: str = "cpu") -> tuple[PointRefiner, dict]:
    """The point refiner of a checkpoint, in eval mode and float32, and the checkpoint's dict."""
    payload = read_checkpoint(path, expected=REFINER_FORMAT)
    model = PointRefiner(_config(payload, RefinerConfig), pretrained=False)
    return _with_weights(model, payload, path).to(device).eval(), payload


def _with_weights(model: torch.nn.Module, payload: dict, path) -> torch.nn.Module:
    state = {k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        raise CheckpointError(f"{path}: weights do not fit the stored architecture ({error})") from None
    return model


def load_model(
    path: str | Path, device: str = "cpu", nms_threshold: float = DetectorConfig.nms_threshold
) -> tuple[torch.nn.Module, dict]:
    """The model of a checkpoint, in eval mode and float32, and the checkpoint's dict.

    ``nms_threshold`` replaces the box IoU of non-maximum suppression stored in the checkpoint
    (a post-processing choice, not part of what was learnt: older checkpoints hold 0.4).
    """
    payload = read_checkpoint(path)
    config = dataclasses.replace(detector_config(payload), nms_threshold=nms_threshold)
    model = build_model(config, pretrained_backbone=False)
    return _with_weights(model, payload, path).to(device).eval(), payload
