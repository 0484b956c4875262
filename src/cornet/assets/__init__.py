"""Files shipped with cornet: T-LESS CAD models (CC BY-SA 4.0) and the trained detector."""

from __future__ import annotations

from pathlib import Path

from cornet.io import InputError

ASSETS = Path(__file__).resolve().parent
TLESS_MODELS = ASSETS / "tless"
TRAINING_OBJECTS = (6, 19, 25, 27, 28)
NEW_OBJECTS = (7, 8, 20, 26, 29)


def tless_model_path(obj_id: int) -> Path:
    """The bundled T-LESS model of ``obj_id`` (one of the ten above)."""
    path = TLESS_MODELS / f"obj_{obj_id:06d}.ply"
    if not path.exists():
        bundled = ", ".join(str(i) for i in sorted(TRAINING_OBJECTS + NEW_OBJECTS))
        raise InputError(f"T-LESS object {obj_id} is not bundled with cornet (bundled: {bundled})")
    return path
