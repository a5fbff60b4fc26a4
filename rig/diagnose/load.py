"""Reading a sweep folder for the diagnosis: the ingest's ``read_sweep`` owns the layout."""

from __future__ import annotations

from pathlib import Path

from rig.protocol.errors import DiagnosisInputError
from rig.vibxpert.sweep_folder import SweepRun, read_sweep


def load_sweep(path: str | Path) -> list[SweepRun]:
    """The runs of the sweep folder ``path`` (SweepRun: frequency_hz, command_pct, valves, periods, record)."""
    path = Path(path)
    if not path.exists():
        raise DiagnosisInputError(f"no such folder: {path}")
    if not path.is_dir():
        raise DiagnosisInputError(f"{path} is not a sweep folder (a directory with sweep.csv)")
    runs = [r for r in read_sweep(path).runs if r.record is not None]
    if not runs:
        raise DiagnosisInputError(f"{path}: the sweep holds no runs")
    return runs
