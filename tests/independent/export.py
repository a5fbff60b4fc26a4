"""VIBXPERT II export files and the sweep manifest, written from /work/shared/spec/measurements.md.

Not rig.vibxpert's writer: the project's parser reading these files is a check of its own.
Layout choices vary the way real files may (decimal comma or point, CRLF or LF, UTF-8 with or
without BOM or Windows-1252, a time column or not), all within the spec's rules.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# quantity -> unit -> factor from SI to the unit
UNITS = {
    "acceleration": {"m/s²": 1.0, "m/s^2": 1.0, "g": 1.0 / 9.80665},
    "velocity": {"mm/s": 1e3, "m/s": 1.0},
    "displacement": {"µm": 1e6, "um": 1e6, "mm": 1e3, "m": 1.0},
}
DEFAULT_UNIT = {"acceleration": "m/s²", "velocity": "mm/s", "displacement": "µm"}
SYMBOL = {"acceleration": "a", "velocity": "v", "displacement": "s"}


def export_text(values_si: np.ndarray, *, quantity: str, unit: str, sample_rate: float, comment: str,
                measurement_id: int, trigger_delay_ms: float = 0.0, decimal: str = ",", newline: str = "\r\n",
                time_column: bool = True, significant: int = 8) -> str:
    """One export file's text."""
    factor = UNITS[quantity][unit]
    head = [
        "PRUFTECHNIK VIBXPERT II;Time waveform",
        "Device;VIB 5.325;SN 54-0999",
        "Measurement point;EHES/Rod/Axial",
        f"Measurement ID;{measurement_id:06d}",
        "Date;24.12.2026",
        "Time;19:00:00",
        "Sensor;VIB 6.142R",
        "Sensitivity;1.02;mV/(m/s²)",
        f"Quantity;{quantity.capitalize()}",
        f"Unit;{unit}",
        f"Trigger;External;{trigger_delay_ms:.6f};ms".replace(".", decimal),
        f"Sample rate;{sample_rate:g};Hz".replace(".", decimal),
        f"Samples;{values_si.size}",
        f"Comment;{comment}",
        "[Data]",
    ]
    v = values_si * factor
    fmt_v = f"%.{significant}e"
    if time_column:
        head.append(f"t [s];{SYMBOL[quantity]} [{unit}]")
        t = np.arange(v.size) / sample_rate
        cells = np.empty(2 * v.size)
        cells[0::2], cells[1::2] = t, v
        data = (f"%.9f;{fmt_v}\n" * v.size) % tuple(cells.tolist())
    else:
        head.append(f"{SYMBOL[quantity]} [{unit}]")
        data = (f"{fmt_v}\n" * v.size) % tuple(v.tolist())
    if decimal == ",":
        data = data.replace(".", ",")
    text = "\n".join(head) + "\n" + data
    return text.replace("\n", newline) if newline != "\n" else text


def write_export(path: Path, text: str, encoding: str = "utf-8") -> None:
    """``encoding``: "utf-8", "utf-8-sig" (with BOM) or "cp1252"."""
    path.write_bytes(text.encode(encoding))


def write_manifest(folder: Path, rows: list[tuple[str, float, float, str, int]]) -> None:
    """sweep.csv: file, frequency_hz, command_pct, valves, periods."""
    lines = ["file,frequency_hz,command_pct,valves,periods"]
    lines += [f"{name},{f:g},{c:g},{m},{p}" for name, f, c, m, p in rows]
    (folder / "sweep.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
