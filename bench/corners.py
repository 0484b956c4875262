"""Corner extraction on T-LESS models: corners found and seconds per model.

    python bench/corners.py [MODELS_DIR]

MODELS_DIR defaults to ../shared/data/tless/models_cad when present, else the ten models
bundled with cornet.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

from cornet.assets import TLESS_MODELS
from cornet.corners import extract_corners
from cornet.mesh import load_mesh


def main() -> None:
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "tless" / "models_cad"
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else shared if shared.is_dir() else TLESS_MODELS
    print("model          faces  corners  convex  load s  extract s")
    for path in sorted(folder.glob("obj_*.ply")):
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = load_mesh(path)
        loaded = time.perf_counter()
        corners = extract_corners(model)
        done = time.perf_counter()
        print(
            f"{path.stem:<12} {len(model.faces):>7} {len(corners):>8}"
            f" {int(corners.convex.sum()):>7} {loaded - start:>7.2f} {done - loaded:>10.2f}"
        )


if __name__ == "__main__":
    main()
