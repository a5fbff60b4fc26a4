"""How values go into the store: arrays compressed losslessly, JSON that refuses what it cannot
keep, numbers checked finite, run file names checked safe, times in UTC."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zlib
from datetime import datetime, timezone
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

# The manifest of a sweep folder; no run may take its name.
MANIFEST_NAME = "sweep.csv"
_COMPRESSION_LEVEL = 6


def utc_now() -> str:
    """The current time, UTC, ISO 8601 with microseconds (e.g. 2025-01-10T14:32:05.123456+00:00)."""
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


def encode_array(a: NDArray[Any]) -> bytes:
    """Lossless, compressed: zlib of the array's .npy bytes (dtype and shape kept)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)
    return zlib.compress(buf.getvalue(), _COMPRESSION_LEVEL)


def decode_array(blob: bytes) -> NDArray[Any]:
    """Inverse of ``encode_array``; zlib's checksum catches a damaged blob."""
    out: NDArray[Any] = np.load(io.BytesIO(zlib.decompress(blob)), allow_pickle=False)
    return out


def samples_f8(values: Any, what: str) -> NDArray[np.float64]:
    """``values`` as contiguous little-endian float64, refused if that would lose anything."""
    a = np.asarray(values)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{what}: samples must be a non-empty 1-D array, got shape {a.shape}")
    kind = a.dtype.kind
    lossless = (
        (kind == "f" and a.dtype.itemsize <= 8)
        or (kind in "iu" and (a.dtype.itemsize <= 4 or bool(np.all(np.abs(a.astype(object)) <= 2**53))))
        or kind == "b"
    )
    if not lossless:
        raise ValueError(f"{what}: samples of dtype {a.dtype} cannot be stored as float64 without loss")
    return np.ascontiguousarray(a, dtype="<f8")


def sha256_of(samples: NDArray[Any]) -> str:
    return hashlib.sha256(samples.tobytes()).hexdigest()


def _json_default(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def dumps(obj: object, what: str) -> str:
    """A dict as JSON text; ValueError naming ``what`` if it is no dict or cannot be written."""
    if not isinstance(obj, dict):
        raise ValueError(f"{what} must be a dict, got {type(obj).__name__}")
    try:
        return json.dumps(obj, default=_json_default, ensure_ascii=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{what} cannot be stored as JSON: {err}") from None


def finite(x: object, what: str) -> float:
    try:
        v = float(x)  # type: ignore[arg-type]  # anything float() takes; the rest is refused below
    except (TypeError, ValueError):
        raise ValueError(f"{what} {x!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} {x!r} must be finite")
    return v


def command(x: object, what: str) -> float:
    c = finite(x, what)
    if not 0 <= c <= 100:
        raise ValueError(f"{what} {x!r} % is outside 0–100 %")
    return c


def check_file_name(name: str) -> str:
    """A run's file name must be a plain name that is safe to create in a sweep folder."""
    if not isinstance(name, str) or not name or name in (".", ".."):
        raise ValueError(f"run file name {name!r} is empty or not a file name")
    if (
        PurePosixPath(name).name != name
        or PureWindowsPath(name).name != name
        or any(ord(c) < 32 or ord(c) == 127 for c in name)
    ):
        raise ValueError(f"run file name {name!r} must be a plain file name (no folder, drive or control character)")
    if name.casefold() == MANIFEST_NAME:
        raise ValueError(f"run file name {name!r} is the sweep folder's manifest")
    return name
