"""Write an ExportRecord as a VIBXPERT II time-waveform export (spec measurements.md).

Used by the emulated VIBXPERT and by the export of stored sweeps, so one
definition of the layout serves both. What it writes, the parser reads back
to the same samples (to the printed precision).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rig.vibxpert.record import STANDARD_GRAVITY, ExportRecord

# SI value -> file value, per unit the writer may emit.
_UNIT_SCALE = {
    "m/s²": 1.0,
    "g": 1.0 / STANDARD_GRAVITY,
    "m/s": 1.0,
    "mm/s": 1e3,
    "m": 1.0,
    "mm": 1e3,
    "µm": 1e6,
}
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
    if record.unit not in _UNIT_SCALE:
        raise ValueError(f"unit {record.unit!r} cannot be written; use one of {', '.join(_UNIT_SCALE)}")
    meta = {k: v for k, v in record.metadata.items()}
    lines = ["PRUFTECHNIK VIBXPERT II;Time waveform"]
    for key in HEADER_ORDER:
        if key in meta:
            lines.append(f"{key};{meta[key]}")
    lines.append(f"Quantity;{record.quantity.capitalize()}")
    lines.append(f"Unit;{record.unit}")
    delay_ms = record.trigger_delay_s * 1e3
    lines.append(f"Trigger;External;{_num(delay_ms, decimal, 6)};ms")
    lines.append(f"Sample rate;{record.sample_rate_hz:g};Hz")
    lines.append(f"Samples;{record.values.size}")
    if "Comment" in meta:
        lines.append(f"Comment;{meta['Comment']}")
    lines.append("[Data]")
    col = _COLUMN[record.quantity]
    values = np.asarray(record.values, dtype=np.float64) * _UNIT_SCALE[record.unit]
    vals = [f"{v:.{digits}g}" for v in values]
    if with_time:
        lines.append(f"t [s];{col} [{record.unit}]")
        t = np.arange(values.size) / record.sample_rate_hz + record.trigger_delay_s
        ts = [f"{x:.9f}" for x in t]
        rows = [f"{a};{b}" for a, b in zip(ts, vals)]
    else:
        lines.append(f"{col} [{record.unit}]")
        rows = vals
    if decimal == ",":
        rows = [r.replace(".", ",") for r in rows]
    return "\n".join(lines + rows) + "\n"


def _num(x: float, decimal: str, digits: int) -> str:
    s = f"{x:.{digits}g}"
    return s.replace(".", ",") if decimal == "," else s


def write_export(path: str | os.PathLike, record: ExportRecord, **fmt) -> Path:
    """Write atomically: a watcher never sees a half-written file under the final name."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(format_export(record, **fmt), encoding="utf-8")
    os.replace(tmp, path)
    return path
