"""Study tables to CSV or Parquet, chosen by the file's suffix; checked before the study runs."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from rig.errors import ConfigError, RigError

SUFFIXES = (".csv", ".parquet")


def check_output(path: str | Path, option: str = "--out", suffixes: Sequence[str] = SUFFIXES) -> Path:
    """Fail before any run: a suffix we cannot write, a missing folder, parquet without pyarrow."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ConfigError(f"{option} {p}: the file must end in {' or '.join(suffixes)}")
    if not p.parent.is_dir():
        raise ConfigError(f"{option} {p}: the folder {p.parent} does not exist")
    if p.suffix.lower() == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ConfigError(f"{option} {p}: writing parquet needs pyarrow (pip install 'ehes-rig[parquet]'); "
                              "or write .csv") from None
    return p


def write_table(path: str | Path, columns: Sequence[str], rows: Sequence[Sequence]) -> None:
    """One row per entry; written to a temporary file and renamed, so a failure leaves no half file."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.part")
    try:
        if p.suffix.lower() == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            data = {c: [r[i] for r in rows] for i, c in enumerate(columns)}
            pq.write_table(pa.table(data), tmp)
        else:
            with open(tmp, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(columns)
                w.writerows([_cell(v) for v in r] for r in rows)
        os.replace(tmp, p)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise RigError(f"cannot write {p}: {err.strerror or err}") from None


def _cell(v):
    # repr of a float round-trips exactly; CSV readers take "nan" and "inf"
    return repr(float(v)) if isinstance(v, (float, np.floating)) else v


def read_table(path: str | Path) -> tuple[list[str], list[list]]:
    """Columns and rows back (numbers as float), for tests and reports."""
    p = Path(path)
    if p.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(p).to_pydict()
        cols = list(t)
        return cols, [list(r) for r in zip(*(t[c] for c in cols))]
    with open(p, newline="") as fh:
        r = csv.reader(fh)
        cols = next(r)
        return cols, [[_parse(v) for v in row] for row in r]


def _parse(v: str):
    try:
        return float(v)
    except ValueError:
        return v
