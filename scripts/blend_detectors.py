"""Two detector checkpoints blended weight by weight (``cornet.detector.interpolate``).

    python scripts/blend_detectors.py FIRST.pt SECOND.pt --weight 0.5 --out BLEND.pt

``--weight`` 0 gives FIRST, 1 gives SECOND. The use: FIRST the shipped detector, SECOND one
fine-tuned from it on new scenes; a blend between them often keeps what each reads best
(docs/transfer.md measures the shipped one). Measure it before shipping it:
``cornet train --eval-only --checkpoint BLEND.pt`` and ``python bench/transfer.py --checkpoint BLEND.pt``.
"""

from __future__ import annotations

import argparse
import sys

from cornet.detector.interpolate import interpolate_checkpoints
from cornet.errors import CornetError


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("first", help="detector checkpoint at weight 0")
    parser.add_argument("second", help="detector checkpoint at weight 1, of the same architecture")
    parser.add_argument("--weight", type=float, required=True, help="share of SECOND, in [0, 1]")
    parser.add_argument("--out", required=True, help="the blended checkpoint (float16, as the shipped one)")
    args = parser.parse_args()
    try:
        path = interpolate_checkpoints(args.first, args.second, args.weight, args.out)
    except CornetError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"{path}: {1 - args.weight:g} × {args.first} + {args.weight:g} × {args.second}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
