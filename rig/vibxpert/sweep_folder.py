"""Sweep folders: export files plus a ``sweep.csv`` manifest (spec measurements.md).

``read_sweep`` imports a folder (every listed file parsed, every problem
reported at once); ``write_sweep`` exports runs in the same layout, so that
reading back what was written gives the same data; ``point_reports`` pairs
the single and dual run of each point and computes the paper's metrics,
reporting a point that lacks a run as incomplete instead of dropping it.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath, PureWindowsPath

from rig.errors import MetricsError
from rig.model.metrics import Harmonics, PointMetrics, analysis_window, point_metrics
from rig.model.table import DEFAULT_PERIODS, SETTLING_PERIODS
from rig.vibxpert.errors import ExportFormatError, SweepFolderError
from rig.vibxpert.parser import decode_export, parse_export
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.writer import write_export

MANIFEST = "sweep.csv"
REQUIRED_COLUMNS = ("file", "frequency_hz", "command_pct", "valves")
OPTIONAL_COLUMNS = ("periods",)
VALVES = ("single", "dual")
DEFAULT_PLC_PERIOD = 1e-3


@dataclass(frozen=True)
class SweepRun:
    """One row of ``sweep.csv`` and, once read, its record."""

    file: str  # name inside the folder
    frequency_hz: float
    command_pct: float
    valves: str  # "single" or "dual"
    periods: int = DEFAULT_PERIODS
    record: ExportRecord | None = field(default=None, compare=False, repr=False)
    line: int | None = field(default=None, compare=False, repr=False)  # manifest line, when read

    @property
    def point_key(self) -> tuple[float, float]:
        return (self.frequency_hz, self.command_pct)


@dataclass(frozen=True)
class Sweep:
    """A sweep folder's runs in manifest order."""

    folder: Path | None
    runs: tuple[SweepRun, ...]
    unlisted: tuple[str, ...] = ()  # regular files in the folder that sweep.csv does not name


@dataclass(frozen=True)
class PointReport:
    """One point of a sweep: its runs, and its metrics once both runs are there."""

    frequency_hz: float
    command_pct: float
    single: SweepRun | None
    dual: SweepRun | None
    metrics: PointMetrics | None = None

    @property
    def complete(self) -> bool:
        return self.single is not None and self.dual is not None

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(v for v, r in (("single", self.single), ("dual", self.dual)) if r is None)


# --------------------------------------------------------------------------- reading


class MissingFolder(SweepFolderError):
    """The folder given is not there at all (not a file where a folder should be)."""

    def __str__(self) -> str:
        return f"no such folder: {self.file}"


def read_manifest(folder: str | os.PathLike) -> list[SweepRun]:
    """The runs listed in ``folder/sweep.csv``, validated row by row (records not read)."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.exists():
        raise MissingFolder(str(folder), None, "no such folder")
    if not folder.is_dir():
        raise SweepFolderError(str(folder), None, "is not a folder")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SweepFolderError(str(path), None, "missing: a sweep folder needs a sweep.csv manifest") from None
    except OSError as e:
        raise SweepFolderError(str(path), None, f"cannot read: {e.strerror or e}") from None
    try:
        text, _ = decode_export(raw, str(path))
    except ExportFormatError as e:
        raise SweepFolderError(e.file, e.line, e.message) from None
    return parse_manifest(text, str(path))


def parse_manifest(text: str, source: str = MANIFEST) -> list[SweepRun]:
    """Runs from the text of a ``sweep.csv``; ``source`` names it in errors."""

    def fail(line, msg):
        return SweepFolderError(source, line, msg)

    lines = text.splitlines()
    for i, ln in enumerate(lines, 1):
        if "\r" in ln:
            raise fail(i, "carriage return inside the line: line endings must be CRLF or LF")
    reader = csv.reader(io.StringIO("\n".join(lines)))
    try:
        rows = [(reader.line_num, r) for r in reader]
    except csv.Error as e:
        raise fail(reader.line_num, f"not valid CSV: {e}") from None
    rows = [(n, r) for n, r in rows if any(c.strip() for c in r)]
    if not rows:
        raise fail(1, f"empty: expected the header {','.join(REQUIRED_COLUMNS)}[,periods]")
    head_line, head = rows[0]
    names = [c.strip().lower() for c in head]
    for c in names:
        if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            raise fail(head_line, f"unknown column {c!r}; the columns are {', '.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)}")
    for c in REQUIRED_COLUMNS:
        if c not in names:
            raise fail(head_line, f"the header has no {c!r} column")
    if len(set(names)) != len(names):
        raise fail(head_line, "a column appears twice in the header")
    col = {c: names.index(c) for c in names}

    runs: list[SweepRun] = []
    seen_file: dict[str, int] = {}
    seen_run: dict[tuple[float, float, str], int] = {}
    for n, r in rows[1:]:
        if len(r) != len(names):
            raise fail(n, f"{len(r)} fields; the header has {len(names)}")
        cell = {c: r[i].strip() for c, i in col.items()}
        name = cell["file"]
        if not name:
            raise fail(n, "empty file name")
        if (
            PurePosixPath(name).name != name
            or PureWindowsPath(name).name != name
            or name in (".", "..")
        ):
            raise fail(n, f"file {name!r} must be a plain name inside the sweep folder")
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in name):  # a newline, a tab, ...: the store refuses them too
            raise fail(n, f"file {name!r} has a control character in its name; rename the file and its sweep.csv line")
        f = _number(cell["frequency_hz"], n, "frequency_hz", fail)
        if not f > 0:
            raise fail(n, f"frequency_hz {cell['frequency_hz']!r} must be positive")
        c = _number(cell["command_pct"], n, "command_pct", fail)
        if not 0 <= c <= 100:
            raise fail(n, f"command_pct {cell['command_pct']!r} is outside 0–100 %")
        valves = cell["valves"].lower()
        if valves not in VALVES:
            raise fail(n, f"valves {cell['valves']!r} is not 'single' or 'dual'")
        periods = DEFAULT_PERIODS
        if "periods" in cell and cell["periods"] != "":
            p = cell["periods"]
            if not (p.isascii() and p.isdigit() and len(p) <= 9):  # "²" is a digit to isdigit, not to int
                raise fail(n, f"periods {p!r} is not a whole number")
            periods = int(p)
            if periods <= SETTLING_PERIODS:
                raise fail(n, f"periods {periods} leaves nothing after the {SETTLING_PERIODS} settling periods")
        if name in seen_file:
            raise fail(n, f"file {name!r} is listed twice (lines {seen_file[name]} and {n})")
        seen_file[name] = n
        key = (f, c, valves)
        if key in seen_run:
            raise fail(n, f"a second {valves} run for f = {f:g} Hz, c = {c:g} % (the first is on line {seen_run[key]})")
        seen_run[key] = n
        runs.append(SweepRun(name, f, c, valves, periods, line=n))
    if not runs:
        raise fail(head_line, "lists no runs")
    return runs


def _number(s: str, line: int, what: str, fail) -> float:
    try:
        if "_" in s:
            raise ValueError(s)
        x = float(s)
    except ValueError:
        raise fail(line, f"{what} {s!r} is not a number") from None
    if not math.isfinite(x):
        raise fail(line, f"{what} {s!r} is not a finite number")
    return x


def read_sweep(folder: str | os.PathLike) -> Sweep:
    """Import a sweep folder: the manifest and every listed file.

    All unreadable files are reported together in one SweepFolderError
    (``.errors`` holds each file's ExportFormatError).
    """
    folder = Path(folder)
    runs = read_manifest(folder)
    errors: list = []
    out: list[SweepRun] = []
    manifest = str(folder / MANIFEST)
    for run in runs:
        path = folder / run.file
        if not path.is_file():
            errors.append(SweepFolderError(manifest, run.line, f"lists {run.file!r}, which is not in the folder"))
            continue
        try:
            out.append(replace(run, record=parse_export(path)))
        except ExportFormatError as e:
            errors.append(e)
    if errors:
        if len(errors) == 1:
            e = errors[0]
            raise SweepFolderError(e.file, e.line, e.message, errors)
        lines = "\n  ".join(str(e) for e in errors)
        raise SweepFolderError(str(folder), None, f"{len(errors)} problems in the sweep folder:\n  {lines}", errors)
    listed = {r.file for r in runs}
    unlisted = tuple(
        sorted(
            p.name
            for p in folder.iterdir()
            if p.is_file() and p.name != MANIFEST and p.name not in listed and not p.name.startswith(".")
        )
    )
    return Sweep(folder, tuple(out), unlisted)


# --------------------------------------------------------------------------- writing


def write_sweep(folder: str | os.PathLike, runs, *, digits: int = 17, **fmt) -> Path:
    """Export ``runs`` (each with a record) as a sweep folder; returns the manifest's path.

    ``digits=17`` prints every sample exactly, so ``read_sweep`` gives the
    same numbers back. Files are written atomically (hidden ``.part`` then
    rename), the manifest last, so a watcher or reader never sees a
    manifest naming a file that is not there yet.
    """
    folder = Path(folder)
    runs = list(runs)
    if not runs:
        raise SweepFolderError(str(folder), None, "no runs to write")
    folder.mkdir(parents=True, exist_ok=True)
    text = io.StringIO()
    with_periods = any(r.periods != DEFAULT_PERIODS for r in runs)
    w = csv.writer(text, lineterminator="\n")
    w.writerow(REQUIRED_COLUMNS + (OPTIONAL_COLUMNS if with_periods else ()))
    names: set[str] = set()
    for r in runs:
        if r.record is None:
            raise SweepFolderError(str(folder / r.file), None, "run has no record to write")
        if r.file in names or PurePosixPath(r.file).name != r.file or PureWindowsPath(r.file).name != r.file:
            raise SweepFolderError(str(folder / r.file), None, "file names must be unique plain names")
        if r.valves not in VALVES:
            raise SweepFolderError(str(folder / r.file), None, f"valves {r.valves!r} is not 'single' or 'dual'")
        names.add(r.file)
        write_export(folder / r.file, r.record, digits=digits, **fmt)
        row = [r.file, _g(r.frequency_hz), _g(r.command_pct), r.valves]
        if with_periods:
            row.append(str(int(r.periods)))
        w.writerow(row)
    path = folder / MANIFEST
    tmp = folder / f".{MANIFEST}.part"
    tmp.write_text(text.getvalue(), encoding="utf-8")
    os.replace(tmp, path)
    return path


def _g(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` (5 rather than 5.0)."""
    s = f"{float(x):g}"
    return s if float(s) == float(x) else repr(float(x))


# --------------------------------------------------------------------------- metrics


def run_duration_s(frequency_hz: float, periods: int = DEFAULT_PERIODS, plc_period: float = DEFAULT_PLC_PERIOD) -> float:
    """How long the PLC plays a run: round(N / (f Ts)) samples of Ts."""
    return round(periods / (frequency_hz * plc_period)) * plc_period


def run_harmonics(run: SweepRun, plc_period: float = DEFAULT_PLC_PERIOD) -> Harmonics:
    """Periodic displacement of one run, after checking the record covers its analysis window."""
    rec = run.record
    if rec is None:
        raise SweepFolderError(run.file, None, "the run has no record (read the folder with read_sweep)")
    duration = run_duration_s(run.frequency_hz, run.periods, plc_period)
    try:
        t0, t1 = analysis_window(run.frequency_hz, duration, run.periods)
        n = rec.values.size
        start = rec.trigger_delay_s
        end = start + (n - 1) / rec.sample_rate_hz
        eps = 1e-9 * max(abs(t1), 1.0)
        if n == 0 or start > t0 + eps or end < t1 - 1.0 / rec.sample_rate_hz - eps:
            raise SweepFolderError(
                rec.source,
                None,
                f"the record covers t = {start:.6g}–{end:.6g} s after the trigger, but the analysis window of "
                f"this run ({run.periods} periods at {run.frequency_hz:g} Hz, {duration:.6g} s) is "
                f"[{t0:.6g}, {t1:.6g}) s",
            )
        return rec.harmonics(run.frequency_hz, duration, run.periods)
    except MetricsError as e:
        raise SweepFolderError(rec.source, None, f"cannot reduce to periodic displacement: {e}") from None


def point_reports(sweep: Sweep | list[SweepRun], plc_period: float = DEFAULT_PLC_PERIOD) -> list[PointReport]:
    """One report per (frequency, command) point, in manifest order; metrics where both runs exist."""
    runs = sweep.runs if isinstance(sweep, Sweep) else tuple(sweep)
    points: dict[tuple[float, float], dict[str, SweepRun]] = {}
    for r in runs:
        points.setdefault(r.point_key, {})[r.valves] = r
    out: list[PointReport] = []
    for (f, c), by in points.items():
        single, dual = by.get("single"), by.get("dual")
        metrics = None
        if single is not None and dual is not None:
            hs, hd = run_harmonics(single, plc_period), run_harmonics(dual, plc_period)
            try:
                metrics = point_metrics(hs, hd)
            except MetricsError as e:
                raise SweepFolderError(
                    single.record.source, None, f"point f = {f:g} Hz, c = {c:g} %: {e}"
                ) from None
        out.append(PointReport(f, c, single, dual, metrics))
    return out

