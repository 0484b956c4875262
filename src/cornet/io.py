"""Files: atomic writes (temporary name, then rename) and image reading with clear errors."""

from __future__ import annotations

import csv
import io
import json
import os
import re
import tempfile
from pathlib import Path

import cv2
import numpy as np

from cornet.errors import CornetError


class InputError(CornetError, ValueError):
    """A user's file that cannot be used; the message names it and says what is wrong."""


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, then rename it to ``path``.

    A crash or a full disk leaves ``path`` as it was, never half written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        os.chmod(temporary, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual mode
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


_NUMBER_LIST = re.compile(r"\[\s+([-+0-9.eE,\s]+?)\s+\]")


def write_json(path: str | Path, data: object, indent: int | None = 1) -> Path:
    """Write ``data`` as JSON, atomically; lists of numbers stay on one line."""
    text = json.dumps(data, indent=indent)
    if indent is not None:
        text = _NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text)
    return write_bytes(path, text.encode())


def write_csv(path: str | Path, rows: list[dict]) -> Path:
    """Write ``rows`` (dicts with the first row's keys) as a CSV with a header, atomically."""
    if not rows:
        raise ValueError(f"{path}: no rows to write")
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return write_bytes(path, buffer.getvalue().encode())


def read_csv(path: str | Path, columns: set[str], what: str) -> list[dict]:
    """The rows of a CSV with a header as dicts of strings, refused (naming the file) where it is
    missing, empty, or lacks any of ``columns``; ``what`` says whose rows it should hold."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file ({what})")
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows or not columns <= set(rows[0]):
        raise InputError(f"{path}: not {what} (needs the columns {', '.join(sorted(columns))})")
    return rows


def read_json(path: str | Path, what: str = "JSON file") -> object:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such {what}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not valid JSON ({error})") from None


def encode_image(image: np.ndarray, extension: str = ".png", quality: int = 95) -> bytes:
    """Encode an RGB (H, W, 3), grey (H, W) uint8 or uint16 image to PNG or JPEG bytes."""
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if extension in (".jpg", ".jpeg") else []
    ok, buffer = cv2.imencode(extension, array, params)
    if not ok:
        raise ValueError(f"cannot encode an image of shape {array.shape} as {extension}")
    return buffer.tobytes()


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB or grey image (the extension picks the format), atomically."""
    path = Path(path)
    return write_bytes(path, encode_image(image, path.suffix.lower() or ".png"))


def read_image(path: str | Path, unchanged: bool = False) -> np.ndarray:
    """Read an image as RGB uint8 (H, W, 3); ``unchanged`` keeps depth/masks as stored."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such image file")
    flags = cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR
    image = cv2.imread(str(path), flags)
    if image is None:
        raise InputError(f"{path}: cannot decode it as an image (corrupt or unknown format)")
    if unchanged:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
