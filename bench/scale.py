"""Throughput of the long jobs with 1 and 2 workers, locally and on Ray, and of training on
one process or two under torchrun.

    python bench/scale.py [--synth-images 48] [--eval-images 8] [--train-steps 30] [--skip ray,train]

Synthesis: default training scenes (720×540, corner labels), images/s including start-up.
Evaluation: the shipped detector and the pose search on rendered single-object scenes of
T-LESS 26, images/s including start-up. Training: the default detector on 384×384 crops,
images/s over the steps after the first five (one process with 2 threads and batch 2,
against two processes under torchrun with 1 thread and batch 1 each: the same images per
step). Ray runs on a local instance of this machine's CPUs.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cornet.assets import TLESS_MODELS
from cornet.data.bop import BopDataset
from cornet.eval.run import image_tasks, run_evaluation
from cornet.synth.dataset import SynthJob, synthesize
from cornet.synth.protocol import single_object_settings
from cornet.synth.scene import SceneSettings


def synth_rates(images: int, where: list[dict], folder: Path) -> list[tuple[str, float]]:
    rows = []
    for index, options in enumerate(where):
        job = SynthJob(SceneSettings(), images=images, seed=0, images_per_scene=4)
        start = time.perf_counter()
        synthesize(folder / f"synth{index}", job, TLESS_MODELS, progress=False, **options)
        rows.append((_name(options), images / (time.perf_counter() - start)))
    return rows


def eval_rates(images: int, where: list[dict], folder: Path) -> list[tuple[str, float]]:
    settings = single_object_settings(26, label_corners=False)
    job = SynthJob(settings, images=images, seed=3, images_per_scene=images, split="test_primesense")
    synthesize(folder / "test", job, TLESS_MODELS, workers=2, progress=False)
    dataset = BopDataset(folder / "test", "test_primesense")
    tasks = image_tasks(dataset, [(0, 26)], None)
    rows = []
    for index, options in enumerate(where):
        start = time.perf_counter()
        run_evaluation(dataset, tasks, folder / f"eval{index}", progress=False, **options)
        rows.append((_name(options), len(tasks) / (time.perf_counter() - start)))
    return rows


_TRAIN = """
import sys
from cornet.detector.train import TrainSettings, train
data, out, batch, threads, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
train(TrainSettings(data=data, out=out, steps=steps, batch_size=batch, crop=(384, 384), threads=threads,
                    workers=0, checkpoint_every=10_000, val_every=10_000), progress=False)
"""


def train_rates(steps: int, folder: Path) -> list[tuple[str, float]]:
    data = folder / "train_data"
    synthesize(data, SynthJob(SceneSettings(), images=64, seed=1), TLESS_MODELS, workers=2, progress=False)
    script = folder / "train.py"
    script.write_text(_TRAIN)
    launches = {
        "1 process, 2 threads, batch 2": [sys.executable, str(script)],
        "torchrun, 2 processes, 1 thread and batch 1 each": [
            sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", str(script),
        ],
    }  # fmt: skip
    rows = []
    for index, (name, command) in enumerate(launches.items()):
        batch, threads = ("2", "2") if index == 0 else ("1", "1")
        out = folder / f"train{index}"
        subprocess.run([*command, str(data), str(out), batch, threads, str(steps)], check=True, capture_output=True)
        with (out / "train_log.csv").open() as stream:
            seconds = [float(row["seconds"]) for row in csv.DictReader(stream)]
        rows.append((name, 2 * (len(seconds) - 5) / (seconds[-1] - seconds[4])))
    return rows


def _name(options: dict) -> str:
    if options.get("ray"):
        return f"Ray (local instance), {options.get('workers') or 'all CPUs as'} actors"
    return f"{options['workers']} process{'es' if options['workers'] > 1 else ''}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--synth-images", type=int, default=48)
    parser.add_argument("--eval-images", type=int, default=8)
    parser.add_argument("--train-steps", type=int, default=30)
    parser.add_argument("--skip", default="", help="comma-separated: ray, train")
    args = parser.parse_args()
    skip = set(args.skip.split(",")) - {""}
    where = [{"workers": 1}, {"workers": 2}]
    if "ray" not in skip:
        import ray

        ray.init(include_dashboard=False, log_to_driver=False)
        where.append({"ray": "auto", "workers": None})
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        print("| job | where | images/s |")
        print("|---|---|---|")
        for name, rate in synth_rates(args.synth_images, where, folder):
            print(f"| cornet synth ({args.synth_images} images) | {name} | {rate:.2f} |", flush=True)
        for name, rate in eval_rates(args.eval_images, where, folder):
            print(f"| cornet eval ({args.eval_images} images of T-LESS 26) | {name} | {rate:.2f} |", flush=True)
        if "train" not in skip:
            for name, rate in train_rates(args.train_steps, folder):
                print(f"| cornet train ({args.train_steps} steps) | {name} | {rate:.2f} |", flush=True)


if __name__ == "__main__":
    main()
