"""CorNet's T-LESS protocol (Table 1) on rendered test scenes, end to end.

    python scripts/tless_protocol.py --out results/protocol [--images 20] [--checkpoint PT] [--refiner PT]

1. renders one test scene per T-LESS test scene of the paper (02 ... 15), with its target
   objects (7, 8, 20, 26, 29: never seen in training) among training objects and clutter,
   as a BOP dataset (OUT/dataset, split test_primesense);
2. runs ``cornet eval`` on the paper's 12 scene:object targets (resumable: rerun to continue);
3. writes the Table-1 report (OUT/table.md, table.csv, recall.png, overlays/).

These are rendered scenes, not T-LESS's photographs. On a real T-LESS download the same
evaluation is:  cornet eval --dataset PATH/tless --split test_primesense --out results/tless
"""

from __future__ import annotations

import argparse
from pathlib import Path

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
    args = parser.parse_args()
    out = Path(args.out)
    dataset = out / "dataset"
    make_protocol_dataset(dataset, TLESS_MODELS, images=args.images, seed=args.seed, workers=args.workers)
    # The scenes stand in for T-LESS's, so they are scored by T-LESS's conventions (ADI for
    # every object). T-LESS's models_eval/ are evenly resampled meshes, which this dataset
    # lacks (its models are the CAD files, whose vertices crowd on fillets): points spread
    # evenly over the surface stand in for them.
    command = ["eval", "--dataset", str(dataset), "--split", SPLIT, "--out", str(out), "--workers", str(args.workers),
               "--dataset-name", "tless", "--points", "sampled"]  # fmt: skip
    if args.checkpoint:
        command += ["--checkpoint", args.checkpoint]
    if args.refiner:
        command += ["--refiner", args.refiner]
    return cornet(command)


if __name__ == "__main__":
    raise SystemExit(main())
