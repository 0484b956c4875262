"""Which objects AD{D|I} scores with ADI: the field's conventions, chosen explicitly.

Published AD{D|I} tables follow the BOP toolkit's ``symmetric_obj_ids`` of each dataset
(``bop_toolkit_lib/dataset_params.py``, Hodaň et al. ECCVW 2016): on T-LESS every object is
scored with ADI, whatever its geometry. cornet uses that list by default for a dataset the
toolkit knows; ``auto`` takes the objects with symmetries (models_info.json, or found from
the geometry); ``none`` scores every object with ADD; a list of ids names them.

MSSD and MSPD do not use this choice: they minimise over the model's own symmetries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cornet.io import InputError

# The BOP toolkit's symmetric_obj_ids (dataset_params.get_model_params), per dataset name.
BOP_SYMMETRIC_OBJ_IDS: dict[str, tuple[int, ...]] = {
    "lm": (3, 7, 10, 11),
    "lmo": (10, 11),
    "tless": tuple(range(1, 31)),
    "tudl": (),
    "tyol": (3, 4, 5, 6, 7, 8, 10, 11, 12, 13, 15, 16, 17, 18, 19, 21),
    "ruapc": (8, 9, 12, 13),
    "icmi": (1, 2, 6),
    "icbin": (1,),
    "itodd": (2, 3, 4, 5, 7, 8, 9, 11, 12, 14, 17, 18, 19, 23, 24, 25, 27, 28),
    "itoddmv": (2, 3, 4, 5, 7, 8, 9, 11, 12, 14, 17, 18, 19, 23, 24, 25, 27, 28),
    "hbs": (10, 12, 18, 29),
    "hb": (6, 10, 11, 12, 13, 14, 18, 24, 29),
    "ycbv": (1, 13, 14, 16, 18, 19, 20, 21),
    "hope": (),
    "hopev2": (),
    "hot3d": (1, 2, 3, 5, 22, 24, 25, 29, 30, 32),
    "handal": (26, 35, 36, 37, 38, 39, 40),
    "ipd": (8, 14, 18, 19, 20),
    "xyzibd": (1, 2, 5, 8, 9, 11, 12, 16, 17),
}
CHOICES = "auto, bop, none or a list of object ids such as 1,5,26"


@dataclass(frozen=True)
class AdConvention:
    """Which objects are scored with ADI (the others with ADD), and how that was decided."""

    name: str  # "bop", "auto", "none" or "ids"
    description: str  # one line for reports
    is_symmetric: Callable[[int], bool]


def bop_name(folder_name: str) -> str | None:
    """The BOP dataset name of a dataset folder (``tless``, ``lmo``, ...), or None."""
    name = folder_name.lower()
    return name if name in BOP_SYMMETRIC_OBJ_IDS else None


def ad_convention(
    choice: str | None, dataset_name: str | None, has_symmetries: Callable[[int], bool] | None = None
) -> AdConvention:
    """The convention for ``choice`` (None: ``bop`` for a dataset the toolkit knows, else ``auto``).

    Args:
        choice: ``auto``, ``bop``, ``none``, a comma-separated list of object ids, or None.
        dataset_name: the BOP dataset name (``tless``, ...), or None when it is not one.
        has_symmetries: obj_id → whether the object has symmetries (needed by ``auto``).
    """
    if choice is None:
        choice = "bop" if dataset_name in BOP_SYMMETRIC_OBJ_IDS else "auto"
    choice = choice.strip().lower()
    if choice == "bop":
        if dataset_name not in BOP_SYMMETRIC_OBJ_IDS:
            named = f"{dataset_name!r} is not" if dataset_name else "the dataset's folder name is not"
            raise InputError(
                f"--symmetric bop: {named} a dataset the BOP toolkit lists "
                f"({', '.join(sorted(BOP_SYMMETRIC_OBJ_IDS))}); name it with --dataset-name, or "
                f"choose {CHOICES}"
            )
        ids = frozenset(BOP_SYMMETRIC_OBJ_IDS[dataset_name])
        listed = "every object" if dataset_name == "tless" else f"objects {_id_text(ids)}"
        return AdConvention("bop", f"ADI for {listed} (BOP toolkit's list for {dataset_name}), ADD otherwise",
                            ids.__contains__)  # fmt: skip
    if choice == "auto":
        if has_symmetries is None:
            raise ValueError("the auto convention needs has_symmetries")
        return AdConvention("auto", "ADI for objects with symmetries (models_info.json or geometry), ADD otherwise",
                            has_symmetries)  # fmt: skip
    if choice == "none":
        return AdConvention("none", "ADD for every object", lambda obj_id: False)
    try:
        ids = frozenset(int(item) for item in choice.split(",") if item.strip())
    except ValueError:
        raise InputError(f"--symmetric must be {CHOICES}. Got {choice!r}") from None
    return AdConvention("ids", f"ADI for objects {_id_text(ids)}, ADD otherwise", ids.__contains__)


def _id_text(ids: frozenset[int]) -> str:
    return ", ".join(str(i) for i in sorted(ids)) if ids else "none"
