"""Where a protocol run's best poses go wrong: the ranking's ceiling, and what the wrong ones sit on.

    python bench/protocol_misses.py results/protocol_depth [--split test_primesense] [--min-visib 0.1]

Reads a ``cornet eval`` (or ``scripts/tless_protocol.py``) output folder, its
``estimates.jsonl`` and the BOP dataset it ran on (``RESULTS/dataset``, else ``--dataset``),
and prints for every target instance seen at ``--min-visib`` or more:

- the share whose best-ranked estimate is within 10% of the diameter (ADI, as the T-LESS
  protocol counts), and the share where *some* returned estimate is (the ranking's ceiling),
  by the instance's visible fraction;
- for each best estimate that is wrong, what it sits on: another part of the scene (its
  origin within half the target's diameter of that part's, across the image), the target
  itself but off, or neither; and the commonest (target ← other part) confusions.

A ranking change can gain at most the gap between the two first shares; what the wrong poses
sit on says whether the scoring or the search is at fault.
"""

from __future__ import annotations

import argparse
import json
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

from cornet.data.bop import BopDataset
from cornet.eval.metrics import adi
from cornet.eval.score import evaluation_points
from cornet.mesh import MeshWarning

VISIBILITY_BINS = ((0.1, 0.3), (0.3, 0.6), (0.6, 0.9), (0.9, 1.01))
THRESHOLD = 0.1  # × diameter
NEAR = 0.5  # × diameter, across the image: an estimate's origin this close to a part's sits on it


def read_estimates(path: Path) -> list[dict]:
    """The image records of an ``estimates.jsonl``, with the file and line named on a bad one."""
    records = []
    with path.open() as stream:
        for number, line in enumerate(stream, 1):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise SystemExit(f"{path}:{number}: not a JSON line ({error.msg})") from None
    return records


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", help="a cornet eval output folder (holds estimates.jsonl)")
    parser.add_argument("--dataset", help="the BOP dataset it ran on (default: RESULTS/dataset)")
    parser.add_argument("--split", default="test_primesense")
    parser.add_argument("--min-visib", type=float, default=0.1, help="instances seen less are not counted")
    args = parser.parse_args()
    warnings.simplefilter("ignore", MeshWarning)
    results = Path(args.results)
    log = results / "estimates.jsonl"
    if not log.is_file():
        raise SystemExit(f"{log}: no such file (is {results} a cornet eval output folder?)")
    dataset = BopDataset(args.dataset or results / "dataset", args.split)
    points, diameters = {}, {}
    rows = []  # (visible fraction, error of the best, least error, where the best sits)
    confusions: Counter = Counter()
    for record in read_estimates(log):
        image = dataset.image(record["scene_id"], record["im_id"])
        for obj_id in map(int, record["pose_seconds"]):
            instances = [g for g in image.gts if g.obj_id == obj_id and (g.visib_fract or 0.0) >= args.min_visib]
            if not instances:
                continue
            truth = instances[0]
            if obj_id not in points:
                points[obj_id] = evaluation_points(dataset, obj_id, "sampled", 2000)
                diameters[obj_id] = dataset.eval_diameter(obj_id)
            estimates = [e for e in record["estimates"] if e["obj_id"] == obj_id]
            errors = [
                adi(np.reshape(e["R"], (3, 3)), np.asarray(e["t"]), truth.pose.R, truth.pose.t, points[obj_id])
                / diameters[obj_id]
                for e in estimates
            ]
            where = ""
            if errors and errors[0] >= THRESHOLD:
                t = np.asarray(estimates[0]["t"])
                across = [np.linalg.norm((t - g.pose.t)[:2]) / diameters[obj_id] for g in image.gts]
                nearest = image.gts[int(np.argmin(across))]
                if min(across) >= NEAR:
                    where = "neither"
                elif nearest.obj_id == obj_id:
                    where = "the target, off"
                else:
                    where = "another part"
                    confusions[(obj_id, nearest.obj_id)] += 1
            rows.append((truth.visib_fract, errors[0] if errors else np.inf, min(errors, default=np.inf), where))
    if not rows:
        raise SystemExit(f"{log}: no target instance seen at {args.min_visib} or more")
    visible = np.array([r[0] for r in rows])
    best = np.array([r[1] for r in rows]) < THRESHOLD
    some = np.array([r[2] for r in rows]) < THRESHOLD
    print(f"{results}: {len(rows)} instances seen at {args.min_visib:g} or more")
    print(f"{'visible':>10} {'instances':>9} {'best within 10%':>15} {'some within 10%':>15}")
    for low, high in VISIBILITY_BINS:
        chosen = (visible >= low) & (visible < high)
        if chosen.any():
            label = f"{low:.1f}-{min(high, 1.0):.1f}"
            print(f"{label:>10} {chosen.sum():>9} {best[chosen].mean():>15.1%} {some[chosen].mean():>15.1%}")
    print(f"{'all':>10} {len(rows):>9} {best.mean():>15.1%} {some.mean():>15.1%}")
    wrong = Counter(r[3] for r in rows if r[3])
    print(f"wrong best estimates ({sum(wrong.values())}): " + ", ".join(f"{k} {v}" for k, v in wrong.most_common()))
    if confusions:
        common = ", ".join(f"{t} on {o}: {n}" for (t, o), n in confusions.most_common(8))
        print(f"target on another part, commonest: {common}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
