"""Corner detector latency per 720×540 image on this CPU, and peak memory.

python bench/detect.py [--checkpoint PT] [--threads 2]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch

from cornet.assets import TLESS_MODELS
from cornet.detector.infer import Detector
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.scene import SceneSettings


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--images", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    maker = SceneMaker(
        SynthJob(SceneSettings(objects=(7, 8, 20, 26, 29), label_corners=False), images=1, seed=9), TLESS_MODELS
    )
    images = [maker.make(0, i).rgb for i in range(args.images)]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    detector = Detector(args.checkpoint)
    detector.detect(images[0])  # warm-up
    times, counts = [], []
    for image in images:
        start = time.perf_counter()
        counts.append(len(detector.detect(image)))
        times.append(time.perf_counter() - start)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"checkpoint {detector.checkpoint}, {args.threads} threads, 720x540 images")
    print(f"latency: median {1000 * np.median(times):.0f} ms, p90 {1000 * np.percentile(times, 90):.0f} ms "
          f"({np.mean(counts):.0f} corners per image)")  # fmt: skip
    print(f"peak memory: {peak / 1024:.0f} MiB resident ({(peak - before) / 1024:.0f} MiB for the detector)")


if __name__ == "__main__":
    main()
