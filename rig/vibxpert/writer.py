"""Write an ExportRecord as a VIBXPERT II time-waveform export (spec measurements.md).

Used by the emulated VIBXPERT and by the export of stored sweeps, so one
definition of the layout serves both. What it writes, the parser reads back
to the same samples (to the printed precision).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rig.vibxpert.record import ExportRecord
from rig.vibxpert.units import UNITS

# Header keys the writer derives from the record's fields; metadata under
# these names (as the parser keeps them) is not written twice.
_DERIVED_KEYS = {"quantity", "unit", "trigger", "sample rate", "samples", "pruftechnik vibxpert ii"}
_COLUMN = {"acceleration": "a", "velocity": "v", "displacement": "x"}

HEADER_ORDER = (
    "Device",
    "Measurement point",
    "Measurement ID",
    "Date",
    "Time",
    "Sensor",
    "Sensitivity",
)


def format_export(record: ExportRecord, *, decimal: str = ".", with_time: bool = True, digits: int = 9) -> str:
    """The export text of ``record`` (LF line endings, no BOM).

    ``record.unit`` selects the file unit; ``record.metadata`` supplies the
    informative header lines (Device, Date, Comment, ...).
    """
    if decimal not in (".", ","):
        raise ValueError(f"decimal separator {decimal!r} must be '.' or ','")
    info = UNITS.get(record.unit)
    if info is None or info[0] != record.quantity:
        ok = ", ".join(u for u, (q, _) in UNITS.items() if q == record.quantity)
        raise ValueError(f"unit {record.unit!r} cannot be written for {record.quantity}; use one of {ok}")
    meta = {k: v for k, v in record.metadata.items()}
    for k, v in meta.items():
        if any(c in str(k) + str(v) for c in "\r\n") or ";" in str(k) or not str(k).strip():
            raise ValueError(f"metadata {k!r}: {v!r} cannot be written as one key;value header line")
    lines = ["PRUFTECHNIK VIBXPERT II;Time waveform"]
    # Keys are case-insensitive (as the parser reads them): the known
    # informative lines in their usual order, then any others, Comment last.
    order = {_norm(k): i for i, k in enumerate(HEADER_ORDER)}
    keyed = [(k, v) for k, v in meta.items() if _norm(k) not in _DERIVED_KEYS and _norm(k) != "comment"]
    known = sorted((kv for kv in keyed if _norm(kv[0]) in order), key=lambda kv: order[_norm(kv[0])])
    lines += [f"{k};{v}" for k, v in known]
    lines += [f"{k};{v}" for k, v in keyed if _norm(k) not in order]
    lines.append(f"Quantity;{record.quantity.capitalize()}")
    lines.append(f"Unit;{record.unit}")
    delay_ms = record.trigger_delay_s * 1e3
    lines.append(f"Trigger;External;{_exact(delay_ms, decimal)};ms")
    lines.append(f"Sample rate;{_exact(record.sample_rate_hz, decimal)};Hz")
    lines.append(f"Samples;{record.values.size}")
    lines += [f"{k};{v}" for k, v in meta.items() if _norm(k) == "comment"]
    lines.append("[Data]")
    col = _COLUMN[record.quantity]
    values = np.asarray(record.values, dtype=np.float64) / info[1]
    # One %-format over all rows (the same conversion as f"{v:.9g}", done in C): the per-value
    # f-strings were most of an emulated run's export time.
    if with_time:
        lines.append(f"t [s];{col} [{record.unit}]")
        t = np.arange(values.size) / record.sample_rate_hz + record.trigger_delay_s
        pairs = np.empty(2 * values.size)
        pairs[0::2], pairs[1::2] = t, values
        data = (f"%.9f;%.{int(digits)}g\n" * values.size) % tuple(pairs.tolist())
    else:
        lines.append(f"{col} [{record.unit}]")
        data = (f"%.{int(digits)}g\n" * values.size) % tuple(values.tolist())
    if decimal == ",":
        data = data.replace(".", ",")
    return "\n".join(lines) + "\n" + data


def _norm(key: str) -> str:
    return " ".join(str(key).lower().split())


def _exact(x: float, decimal: str) -> str:
    """The shortest text that reads back as exactly ``x`` (25600 rather than 25600.0)."""
    s = f"{x:g}"
    if float(s) != x:
        s = repr(float(x))
    return s.replace(".", ",") if decimal == "," else s


def write_export(path: str | os.PathLike, record: ExportRecord, **fmt) -> Path:
    """Write atomically: a watcher never sees a half-written file under the final name."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(format_export(record, **fmt), encoding="utf-8")
    os.replace(tmp, path)
    return path
