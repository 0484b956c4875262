"""Corner detector latency per 720×540 image on this CPU, and peak memory, per runtime.

    python bench/detect.py [--checkpoint PT] [--threads 2] [--images 10] [--runtimes torch,onnx]

Each runtime runs in a process of its own (so each peak memory is its own, the rendering's
not counted) on the same rendered images of the unseen T-LESS objects; the ONNX graph is exported first where the
``onnx`` extra is installed. Prints a table: latency median and p90, corners per image, peak
resident memory.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import tempfile
import time
from pathlib import Path

import numpy as np


def _peak_mib() -> float:
    """This process's peak resident memory (VmHWM; unlike getrusage's, not inherited over exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _render(images: int) -> list[np.ndarray]:
    from cornet.assets import TLESS_MODELS
    from cornet.synth.dataset import SceneMaker, SynthJob
    from cornet.synth.scene import SceneSettings

    maker = SceneMaker(
        SynthJob(SceneSettings(objects=(7, 8, 20, 26, 29), label_corners=False), images=1, seed=9), TLESS_MODELS
    )
    return [maker.make(0, i).rgb for i in range(images)]


def _measure(runtime: str, checkpoint: str | None, threads: int, frames: list[np.ndarray]) -> dict:
    import torch

    from cornet.detector.infer import Detector

    torch.set_num_threads(threads)
    before = _peak_mib()
    detector = Detector(checkpoint, runtime=runtime)
    detector.detect(frames[0])  # warm-up
    times, found = [], []
    for frame in frames:
        start = time.perf_counter()
        found.append(detector.detect(frame))
        times.append(time.perf_counter() - start)
    peak = _peak_mib()
    return {
        "runtime": runtime,
        "median_ms": 1000 * float(np.median(times)),
        "p90_ms": 1000 * float(np.percentile(times, 90)),
        "corners": float(np.mean([len(d) for d in found])),
        "detections": found,
        "peak_mib": peak,
        "detector_mib": peak - before,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--images", type=int, default=10)
    parser.add_argument("--runtimes", default="torch,onnx")
    args = parser.parse_args()
    runtimes = args.runtimes.split(",")
    checkpoints = dict.fromkeys(runtimes, args.checkpoint)
    frames = _render(args.images)
    with tempfile.TemporaryDirectory() as folder:
        if "onnx" in runtimes:
            from cornet.detector.infer import DEFAULT_CHECKPOINT
            from cornet.detector.onnx_graph import export_onnx

            checkpoints["onnx"] = str(export_onnx(args.checkpoint or DEFAULT_CHECKPOINT, Path(folder) / "d.onnx"))
        context = multiprocessing.get_context("spawn")
        rows = []
        for runtime in runtimes:
            with context.Pool(1) as pool:
                rows.append(pool.apply(_measure, (runtime, checkpoints[runtime], args.threads, frames)))
    print(f"checkpoint {args.checkpoint or 'shipped'}, {args.threads} threads, {args.images} images of 720x540")
    print("| runtime | latency median | p90 | corners per image | peak memory (of it the detector) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['runtime']} | {r['median_ms']:.0f} ms | {r['p90_ms']:.0f} ms | {r['corners']:.0f} "
            f"| {r['peak_mib']:.0f} MiB ({r['detector_mib']:.0f} MiB) |"
        )
    if len(rows) == 2:
        print(f"{rows[1]['runtime']} / {rows[0]['runtime']} speed: {rows[0]['median_ms'] / rows[1]['median_ms']:.2f}x")
        print(_agreement(rows[0]["detections"], rows[1]["detections"]))


def _agreement(first: list, second: list) -> str:
    """Largest differences between two runtimes' detections, each matched to the nearest box."""
    box, point, score, counts = 0.0, 0.0, 0.0, 0
    for a, b in zip(first, second, strict=True):
        counts += abs(len(a) - len(b))
        for k in range(len(a)):
            if not len(b):
                break
            j = int(np.argmin(np.abs(b.boxes - a.boxes[k]).max(axis=1)))
            box = max(box, float(np.abs(b.boxes[j] - a.boxes[k]).max()))
            point = max(point, float(np.abs(b.points[j] - a.points[k]).max()))
            score = max(score, float(abs(b.scores[j] - a.scores[k])))
    return (
        f"agreement over {len(first)} images: boxes within {box:.3f} px, control points within {point:.3f} px, "
        f"scores within {score:.1e}; {counts} detections more or fewer in all"
    )


if __name__ == "__main__":
    main()
