"""The detector as one ONNX graph, and running it with onnxruntime (``pip install 'cornet[onnx]'``).

The whole detector goes into the graph: backbone, RPN, RoI heads, control-point branch and
non-maximum suppression, for one RGB image (3, H, W) in [0, 1] of any size. The graph keeps
what a checkpoint keeps beside its weights as ONNX metadata (format, cornet version,
control-point spacing), so a file from another format is refused with a clear message.

An exported file is traced through torchvision's TorchScript-based exporter (opset 17),
which knows the detection models' RoI align and NMS.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from cornet import __version__
from cornet.detector.checkpoint import CheckpointError, detector_config, load_model
from cornet.errors import CornetError

ONNX_FORMAT = "cornet-detector-onnx/1"
OPSET = 17
OUTPUTS = ("boxes", "scores", "labels", "control_points")
EXTRA_HINT = "the ONNX runtime needs the optional extra: pip install 'cornet[onnx]'"


def _import(name: str):
    try:
        return __import__(name)
    except ImportError:
        raise CornetError(f"{name} is not installed; {EXTRA_HINT}") from None


def export_onnx(checkpoint: str | Path, out: str | Path, example_size: tuple[int, int] = (480, 640)) -> Path:
    """Write the detector of ``checkpoint`` as an ONNX graph to ``out`` (atomically).

    ``example_size`` (H, W) is the image traced; the graph takes any size.
    """
    onnx = _import("onnx")
    model, payload = load_model(checkpoint)
    example = torch.rand(3, *example_size, generator=torch.Generator().manual_seed(0))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    os.close(handle)
    try:
        # The tracer warns of every Python-side check in torchvision's detection code; the
        # graph's outputs are checked against torch's at several image sizes in the tests.
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                model,
                ([example],),
                temporary,
                opset_version=OPSET,
                dynamo=False,
                input_names=["image"],
                output_names=list(OUTPUTS),
                dynamic_axes={"image": {1: "height", 2: "width"}, **{name: {0: "detections"} for name in OUTPUTS}},
            )
        graph = onnx.load(temporary)
        metadata = {
            "format": ONNX_FORMAT,
            "cornet_version": __version__,
            "spacing": str(float(payload["spacing"])),
            "label_orders": detector_config(payload).label_orders,
            "checkpoint_step": str(payload.get("step", "")),
        }
        for key, value in metadata.items():
            entry = graph.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.save(graph, temporary)
        os.replace(temporary, out)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    return out


def cached_export(checkpoint: str | Path) -> Path:
    """The ONNX graph of ``checkpoint``, exported once into the user's cache (keyed by the
    checkpoint's bytes and this cornet's version)."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise CheckpointError(f"{checkpoint}: no such checkpoint file")
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cornet"
    path = cache / f"detector-{digest}-{__version__}.onnx"
    if not path.exists():
        print(f"exporting {checkpoint} to {path} (once)", flush=True)
        export_onnx(checkpoint, path)
    return path


class OnnxDetectorModel:
    """An exported detector under onnxruntime, called like the torch model: a list of image
    tensors (3, H, W) → a list of dicts of ``OUTPUTS`` as tensors."""

    def __init__(self, path: str | Path, threads: int | None = None) -> None:
        ort = _import("onnxruntime")
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"{path}: no such ONNX file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises its own types for foreign or corrupt files
            raise CheckpointError(f"{path}: not a readable ONNX file ({type(error).__name__}: {error})") from None
        metadata = self.session.get_modelmeta().custom_metadata_map
        if metadata.get("format") != ONNX_FORMAT:
            found = metadata.get("format", "no cornet format field")
            raise CheckpointError(
                f"{path}: ONNX detector format {found!r} (cornet {metadata.get('cornet_version', '?')}); "
                f"this cornet {__version__} reads {ONNX_FORMAT!r}: export it again with cornet export --onnx"
            )
        self.path = path
        self.spacing = float(metadata["spacing"])
        self.label_orders = metadata.get("label_orders", "cyclic")

    def __call__(self, images: list[torch.Tensor]) -> list[dict[str, torch.Tensor]]:
        results = []
        for image in images:
            outputs = self.session.run(list(OUTPUTS), {"image": np.ascontiguousarray(image.cpu().numpy())})
            results.append({name: torch.from_numpy(value) for name, value in zip(OUTPUTS, outputs, strict=True)})
        return results
