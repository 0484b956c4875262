"""CorNet's T-LESS protocol (Table 1) on rendered test scenes, end to end.

    python scripts/tless_protocol.py --out results/protocol [--images 20] [--checkpoint PT] [--refiner PT] [--repeats 3]
                                     [--no-mirrored-search] [--no-stop-when-clear] [--depth]

1. renders one test scene per T-LESS test scene of the paper (02 ... 15), with its target
   objects (7, 8, 20, 26, 29: never seen in training) among training objects and clutter,
   as a BOP dataset (OUT/dataset, split test_primesense);
2. runs ``cornet eval`` on the paper's 12 scene:object targets (resumable: rerun to continue);
3. writes the Table-1 report (OUT/table.md, table.csv, recall.png, overlays/);
4. with ``--repeats N``, runs the evaluation N − 1 times more with the detected control points
   moved by 0.01 px (``cornet eval --jitter-px``, seeds 1 … N − 1; OUT/jitter_K/), and writes
   OUT/spread.md: each run's averages and their mean and spread. The pose search's discrete
   choices (which poses are refined, scored, kept) turn such a change into a different result
   for some images; differences between two searches smaller than that spread are not evidence;
5. with ``--depth``, the evaluation uses the scenes' depth images, drawn with a structured-light
   camera's faults (``cornet.synth.depth_sensor``): ``cornet eval --depth``.

These are rendered scenes, not T-LESS's photographs. On a real T-LESS download the same
evaluation is:  cornet eval --dataset PATH/tless --split test_primesense --out results/tless
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from cornet.assets import TLESS_MODELS
from cornet.cli import main as cornet
from cornet.synth.protocol import SPLIT, make_protocol_dataset


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/protocol", help="output folder (default: %(default)s)")
    parser.add_argument("--images", type=int, default=20, help="images per scene (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=2019, help="scene seed (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default: %(default)s)")
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--refiner", help="point refiner checkpoint (cornet train-refiner; default: none)")
    parser.add_argument(
        "--mirrored-search", action=argparse.BooleanOptionalAction,
        help="the pose search with its mirrored search beside it (cornet eval --mirrored-search; default: on)",
    )  # fmt: skip
    parser.add_argument(
        "--stop-when-clear", action=argparse.BooleanOptionalAction,
        help="the pose search stops after its cheap first search where its pose is clear (default: on)",
    )  # fmt: skip
    parser.add_argument("--depth", action="store_true", help="RGB-D: cornet eval --depth on the scenes' depth")
    parser.add_argument(
        "--repeats", type=int, default=1, help="evaluations, all but the first jittered (default: %(default)s)"
    )
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    out = Path(args.out)
    dataset = out / "dataset"
    make_protocol_dataset(dataset, TLESS_MODELS, images=args.images, seed=args.seed, workers=args.workers)
    # The scenes stand in for T-LESS's, so they are scored by T-LESS's conventions (ADI for
    # every object). T-LESS's models_eval/ are evenly resampled meshes, which this dataset
    # lacks (its models are the CAD files, whose vertices crowd on fillets): points spread
    # evenly over the surface stand in for them.
    command = ["eval", "--dataset", str(dataset), "--split", SPLIT, "--workers", str(args.workers),
               "--dataset-name", "tless", "--points", "sampled"]  # fmt: skip
    if args.checkpoint:
        command += ["--checkpoint", args.checkpoint]
    if args.refiner:
        command += ["--refiner", args.refiner]
    if args.mirrored_search is not None:
        command += ["--mirrored-search" if args.mirrored_search else "--no-mirrored-search"]
    if args.stop_when_clear is not None:
        command += ["--stop-when-clear" if args.stop_when_clear else "--no-stop-when-clear"]
    if args.depth:
        command += ["--depth"]
    runs = [out] + [out / f"jitter_{k}" for k in range(1, args.repeats)]
    for k, run in enumerate(runs):
        jitter = ["--jitter-px", str(JITTER_PX), "--jitter-seed", str(k)] if k else []
        status = cornet([*command, "--out", str(run), *jitter])
        if status:
            return status
        print(search_seconds(run / "estimates.jsonl"))
    if len(runs) > 1:
        spread = spread_table(runs)
        (out / "spread.md").write_text(spread)
        print(spread)
    return 0


JITTER_PX = 0.01
FIGURES = ("per image: 10%", "20%", "30% of the detected", "detection", "per instance: 10% of all", "AR")


def search_seconds(estimates: Path) -> str:
    """The pose search's seconds per object and image of a run (median, p90; detection left
    out), and the share of searches that stopped after the first, from its estimates.jsonl."""
    seconds, first_only = [], []
    for line in estimates.read_text().splitlines():
        entry = json.loads(line)
        for obj_id, value in entry["pose_seconds"].items():
            seconds.append(value)
            first_only.append(entry.get("searches", {}).get(obj_id) == 1)
    median, p90 = np.median(seconds), np.percentile(seconds, 90)
    return (f"{estimates.parent}: search {median:.2f} s median, {p90:.2f} s p90 per object and image "
            f"({len(seconds)} searches, {np.mean(first_only):.0%} stopped after the first)")  # fmt: skip


def averages(table_csv: Path) -> list[float]:
    """The Average row of a run's Table 1 (``FIGURES``) from its table.csv: the targets' mean
    of each percentage, as table.md averages them, and AR over all instances."""
    with table_csv.open() as stream:
        rows = list(csv.DictReader(stream))
    mean = [float(np.mean([float(r[key]) for r in rows]))
            for key in ("image_ad_10", "image_ad_20", "image_ad_30", "image_detection", "ad_10_all")]  # fmt: skip
    instances = np.array([int(r["instances"]) for r in rows])
    return mean + [float(np.sum(instances * [float(r["ar"]) for r in rows]) / instances.sum())]


def spread_table(runs: list[Path]) -> str:
    """Markdown: each run's averages, then their mean and standard deviation."""
    figures = np.array([averages(run / "table.csv") for run in runs])  # (runs, figures)
    lines = ["| run | " + " | ".join(FIGURES) + " |", "|---" * (len(FIGURES) + 1) + "|"]
    for run, values in zip(runs, figures, strict=True):
        lines.append(f"| {run.name} | " + " | ".join(_cell(v, k) for k, v in enumerate(values)) + " |")
    mean, spread = figures.mean(axis=0), figures.std(axis=0)
    summary = [f"{_cell(mean[k], k)} (± {_cell(spread[k], k)})" for k in range(len(FIGURES))]
    lines.append("| **mean (± sd)** | " + " | ".join(summary) + " |")
    return (
        "\n".join(lines)
        + f"\n\nThe first run as detected, the others with every detected control point moved by "
        f"Gaussian noise of {JITTER_PX} px (`cornet eval --jitter-px`).\n"
    )


def _cell(value: float, figure: int) -> str:
    return f"{value:.3f}" if FIGURES[figure] == "AR" else f"{value:.1f}"


if __name__ == "__main__":
    raise SystemExit(main())
