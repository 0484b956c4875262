"""BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time``.

R is row-major, 9 numbers separated by spaces; t is 3 numbers in mm; time is the seconds
spent on the image, the same for every row of an image (BOP 2019 format).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cornet.geometry import Pose, nearest_rotation
from cornet.io import InputError, write_bytes

HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass(frozen=True)
class Estimate:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    pose: Pose
    time: float


def format_row(e: Estimate) -> list[str]:
    return [
        str(e.scene_id),
        str(e.im_id),
        str(e.obj_id),
        f"{e.score:.6f}",
        " ".join(f"{v:.8f}" for v in e.pose.R.ravel()),
        " ".join(f"{v:.4f}" for v in e.pose.t),
        f"{e.time:.4f}",
    ]


def write_results(path: str | Path, estimates: list[Estimate]) -> Path:
    """Write a BOP results CSV atomically."""
    lines = [",".join(HEADER)] + [",".join(format_row(e)) for e in estimates]
    return write_bytes(path, ("\n".join(lines) + "\n").encode())


def read_results(path: str | Path) -> list[Estimate]:
    """Read a BOP results CSV (any method's); rotations are re-orthonormalised."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such results file")
    estimates = []
    with path.open(newline="") as stream:
        reader = csv.DictReader(stream)
        if reader.fieldnames is None or [f.strip() for f in reader.fieldnames] != HEADER:
            raise InputError(f"{path}: not a BOP results CSV (header must be {','.join(HEADER)})")
        for line, row in enumerate(reader, start=2):
            try:
                R = np.array(row["R"].split(), float).reshape(3, 3)
                t = np.array(row["t"].split(), float).reshape(3)
                estimates.append(
                    Estimate(
                        int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"]), float(row["score"]),
                        Pose(nearest_rotation(R), t), float(row["time"]),
                    )
                )  # fmt: skip
            except (ValueError, TypeError) as error:
                raise InputError(f"{path}, line {line}: malformed row ({error})") from None
    return estimates
