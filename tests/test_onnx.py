"""The detector as an ONNX graph: the same detections as torch, clear errors for foreign files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import hide_package

from cornet.assets import TLESS_MODELS
from cornet.cli import main
from cornet.detector.checkpoint import CheckpointError
from cornet.detector.infer import DEFAULT_CHECKPOINT, Detector
from cornet.errors import CornetError
from cornet.io import read_image, read_json
from cornet.synth.dataset import SynthJob, synthesize
from cornet.synth.scene import SceneSettings

try:
    import onnxruntime  # noqa: F401

    HAVE_ONNX = True
except ImportError:
    HAVE_ONNX = False

needs_onnx = pytest.mark.skipif(not HAVE_ONNX, reason="ONNX needs the optional extra: pip install 'cornet[onnx]'")


@pytest.fixture(scope="module")
def scene_images(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "data"
    job = SynthJob(SceneSettings(objects=(19, 25, 27), instances=(3, 4), primitives=(0, 1)), images=2, seed=5)
    synthesize(out, job, TLESS_MODELS, workers=1, progress=False)
    return sorted((out / "train_synth" / "000000" / "rgb").iterdir())


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "detector.onnx"
    assert main(["export", "--onnx", str(path)]) == 0
    return path


@needs_onnx
def test_onnx_graph_gives_the_torch_detections_at_any_image_size(scene_images, exported):
    by_torch = Detector(score_threshold=0.05)
    by_onnx = Detector(exported, score_threshold=0.05, runtime="onnx")
    assert (by_onnx.spacing, by_onnx.label_orders) == (by_torch.spacing, by_torch.label_orders)
    for path, (height, width) in zip(scene_images, [(540, 720), (420, 600)], strict=True):
        image = np.ascontiguousarray(read_image(path)[:height, :width])
        a, b = by_torch.detect(image), by_onnx.detect(image)
        assert len(a) > 20
        # The same detections but for those at the score threshold, which rounding may move.
        clear_a, clear_b = a.above(0.05 + 1e-3), b.above(0.05 + 1e-3)
        assert abs(len(clear_a) - len(clear_b)) <= int(np.sum(np.abs(a.scores - 0.05) < 1e-3))
        for k in range(min(len(clear_a), len(clear_b))):
            j = int(np.argmin(np.abs(clear_b.boxes - clear_a.boxes[k]).max(axis=1)))
            assert np.abs(clear_b.boxes[j] - clear_a.boxes[k]).max() < 0.5
            assert np.abs(clear_b.points[j] - clear_a.points[k]).max() < 0.5
            assert abs(clear_b.scores[j] - clear_a.scores[k]) < 1e-3


@needs_onnx
def test_detect_command_runs_the_onnx_graph(scene_images, exported, tmp_path):
    out = tmp_path / "detections.json"
    command = ["detect", str(scene_images[0]), "--runtime", "onnx", "--checkpoint", str(exported), "--out", str(out)]
    assert main(command) == 0
    written = read_json(out)
    assert len(written["detections"]) > 10 and written["label_orders"] == "cyclic"


@needs_onnx
def test_foreign_and_corrupt_onnx_files_fail_clearly(exported, tmp_path):
    import onnx

    graph = onnx.load(exported)
    for entry in graph.metadata_props:
        if entry.key == "format":
            entry.value = "cornet-detector-onnx/0"
    onnx.save(graph, tmp_path / "old.onnx")
    with pytest.raises(CheckpointError, match=r"format 'cornet-detector-onnx/0'.*export it again"):
        Detector(tmp_path / "old.onnx", runtime="onnx")
    (tmp_path / "broken.onnx").write_bytes(b"not a graph")
    with pytest.raises(CheckpointError, match="not a readable ONNX file"):
        Detector(tmp_path / "broken.onnx", runtime="onnx")
    with pytest.raises(CornetError, match="run it with --runtime onnx"):
        Detector(exported)


def test_onnx_runtime_without_the_extra_names_it(monkeypatch):
    hide_package(monkeypatch, "onnxruntime")
    with pytest.raises(CornetError, match=r"cornet\[onnx\]"):
        Detector(DEFAULT_CHECKPOINT.with_suffix(".onnx"), runtime="onnx")


@needs_onnx
def test_onnx_runtime_on_a_checkpoint_exports_it_once_into_the_cache(exported, tmp_path, monkeypatch, capsys):
    import shutil

    from cornet.detector import onnx_graph

    exports = []

    def export_once_more(checkpoint, out):  # the real export is the `exported` fixture's
        exports.append(checkpoint)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        return Path(shutil.copyfile(exported, out))

    monkeypatch.setattr(onnx_graph, "export_onnx", export_once_more)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    first = Detector(runtime="onnx")
    second = Detector(runtime="onnx")
    assert exports == [DEFAULT_CHECKPOINT]
    assert capsys.readouterr().out.count("exporting") == 1
    assert first.model.path == second.model.path and first.model.path.parent == tmp_path / "cornet"
