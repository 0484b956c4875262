"""Synthetic data throughput: images per second at 720×540 with corner labels, and disk use.

python bench/synth.py [--images 200] [--workers 2] [--looks plain,photo]

``photo``: ``cornet synth --photo``'s scenes (stable rests, print, shadows, the camera model).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from cornet.assets import TLESS_MODELS
from cornet.synth.dataset import SynthJob, synthesize
from cornet.synth.scene import SceneSettings, photo_settings


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--images", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--looks", default="plain,photo", help="comma-separated: plain, photo (default: %(default)s)")
    args = parser.parse_args()
    for look in args.looks.split(","):
        settings = {"plain": SceneSettings(), "photo": photo_settings(SceneSettings())}[look]
        with tempfile.TemporaryDirectory() as folder:
            out = Path(folder) / "synth"
            start = time.perf_counter()
            synthesize(out, SynthJob(settings, images=args.images, seed=0), TLESS_MODELS, args.workers, progress=False)
            elapsed = time.perf_counter() - start
            size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
        print(f"{look}: {args.images} images (720x540, corner labels, {args.workers} workers) in {elapsed:.1f} s: "
              f"{args.images / elapsed:.1f} images/s including start-up; "
              f"{size / args.images * 1000 / 2**20:.0f} MiB per 1000 images", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
