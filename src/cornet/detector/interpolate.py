"""Two detectors of one architecture blended weight by weight (Wortsman et al. 2022, WiSE-FT).

A detector fine-tuned on new scenes (photo-like ones) forgets part of what its starting point
read well (the plain renders); the straight line between the two sets of weights often keeps
most of both, since a fine-tuned network stays in its starting point's basin. Checked by
measurement, not assumed: ``bench/transfer.py`` and ``cornet train --eval-only`` on the blend.
"""

from __future__ import annotations

import io
from pathlib import Path

import torch

from cornet.detector.checkpoint import CheckpointError, read_checkpoint
from cornet.io import write_bytes

SHIPPED_FIELDS = ("format", "cornet_version", "config", "spacing", "input_size", "step")


def interpolate_states(first: dict, second: dict, weight: float) -> dict:
    """``(1 - weight) · first + weight · second`` for each floating-point tensor of two state
    dicts with the same keys and shapes; integer tensors (BatchNorm's batch counters) are
    taken from ``first``. The result is float32 (each input is read as float32)."""
    if not 0.0 <= weight <= 1.0:
        raise CheckpointError(f"interpolation weight must lie in [0, 1], got {weight}")
    if first.keys() != second.keys():
        only = sorted(set(first) ^ set(second))[:3]
        raise CheckpointError(f"the two detectors' weights differ in their layers (e.g. {only})")
    blended = {}
    for key, a in first.items():
        b = second[key]
        if a.shape != b.shape:
            shapes = f"{tuple(a.shape)}, {tuple(b.shape)}"
            raise CheckpointError(f"the two detectors' weights differ in shape at {key}: {shapes}")
        if a.is_floating_point():
            blended[key] = torch.lerp(a.float(), b.float(), weight)
        else:
            blended[key] = a.clone()
    return blended


def interpolate_checkpoints(first: str | Path, second: str | Path, weight: float, out: str | Path) -> Path:
    """Write the blend of two detector checkpoints (``weight`` 0: ``first``, 1: ``second``) to
    ``out``, stored in float16 as the shipped detector is. Their architecture and control-point
    spacing must agree; ``out`` keeps ``first``'s other fields and records where it came from."""
    payloads = [read_checkpoint(path) for path in (first, second)]
    for field in ("config", "spacing", "input_size"):
        if payloads[0].get(field) != payloads[1].get(field):
            raise CheckpointError(f"{first} and {second} differ in {field}: they cannot be blended")
    state = interpolate_states(payloads[0]["model"], payloads[1]["model"], weight)
    # A shipped detector's fields only: a training checkpoint's optimizer and random states
    # (cornet.detector.train) belong to its own weights, not to the blend.
    payload = {key: value for key, value in payloads[0].items() if key in SHIPPED_FIELDS}
    payload["model"] = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    payload["interpolated"] = {"first": str(first), "second": str(second), "weight": float(weight)}
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return write_bytes(out, buffer.getvalue())
