"""Runs in the store: a point's single and dual run, each with its record (samples compressed
losslessly, their checksum verified on every read) and optionally the PLC's command table."""

from __future__ import annotations

import json
import sqlite3
import zlib
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.model.metrics import QUANTITIES
from rig.model.table import DEFAULT_PERIODS, SETTLING_PERIODS
from rig.protocol.runs import VALVES
from rig.store.connection import Database
from rig.store.encoding import (
    check_file_name,
    decode_array,
    dumps,
    encode_array,
    finite,
    samples_f8,
    sha256_of,
    utc_now,
)
from rig.store.errors import StoreError
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import SweepRun


def run_row(valves: str, record: ExportRecord, file_name: str, table_counts: NDArray[Any] | None,
            periods: int) -> dict[str, Any]:
    """The ``runs`` row of a run, every value checked; ValueError naming what is wrong."""
    if valves not in VALVES:
        raise ValueError(f"valves {valves!r} is not one of {', '.join(VALVES)}")
    check_file_name(file_name)
    if not isinstance(record, ExportRecord):
        raise ValueError(f"record must be an ExportRecord, got {type(record).__name__}")
    if record.quantity not in QUANTITIES:
        raise ValueError(f"quantity {record.quantity!r} is not one of {', '.join(QUANTITIES)}")
    rate = finite(record.sample_rate_hz, "sample rate")
    if rate <= 0:
        raise ValueError(f"sample rate {record.sample_rate_hz!r} Hz must be positive")
    if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) or periods <= SETTLING_PERIODS:
        raise ValueError(
            f"periods {periods!r} must be a whole number above the {SETTLING_PERIODS} settling periods"
        )
    samples = samples_f8(record.values, f"run {file_name}")
    table_blob = None
    if table_counts is not None:
        table = np.asarray(table_counts)
        if table.dtype == object:
            raise ValueError(f"run {file_name}: the command table must be a numeric array")
        table_blob = encode_array(table)
    return {
        "valves": valves,
        "file_name": file_name,
        "quantity": record.quantity,
        "unit": str(record.unit),
        "sample_rate_hz": rate,
        "trigger_delay_s": finite(record.trigger_delay_s, "trigger delay"),
        "metadata_json": dumps(dict(record.metadata), "record metadata"),
        "source": str(record.source),
        "n_samples": int(samples.size),
        "samples": encode_array(samples),
        "samples_sha256": sha256_of(samples),
        "table_counts": table_blob,
        "periods": int(periods),
    }


class Runs:
    def __init__(self, db: Database):
        self.db = db

    def add(self, point_id: int, valves: str, record: ExportRecord, file_name: str,
            table_counts: NDArray[Any] | None = None, *, periods: int = DEFAULT_PERIODS) -> int:
        """Store one run's record (samples compressed, lossless) and optionally the PLC table.

        A point has at most one ``single`` and one ``dual`` run, and file names
        are unique within a sweep (ignoring case), so the sweep exports to one folder.
        """
        row = run_row(valves, record, file_name, table_counts, periods)
        op = f"add {valves} run to point {point_id}"
        with self.db.write(op) as conn:
            (sweep_id,) = self.db.one(conn, "SELECT sweep_id FROM points WHERE id = ?", (point_id,), op,
                                      f"point {point_id}")
            return self.insert(conn, op, sweep_id, point_id, row)

    def insert(self, conn: sqlite3.Connection, op: str, sweep_id: int, point_id: int, row: dict[str, Any]) -> int:
        """Insert a checked row (``run_row``) inside the caller's transaction."""
        if conn.execute("SELECT 1 FROM runs WHERE point_id = ? AND valves = ?", (point_id, row["valves"])).fetchone():
            raise StoreError(self.db.path, op, f"point {point_id} already has a {row['valves']} run")
        name = row["file_name"].casefold()
        for (other,) in conn.execute(
            "SELECT r.file_name FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ?", (sweep_id,)
        ):
            if other.casefold() == name:
                raise StoreError(self.db.path, op, f"sweep {sweep_id} already has a run file named {other!r}")
        cols = list(row) + ["point_id", "created_at"]
        cur = conn.execute(
            f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
            (*row.values(), point_id, utc_now()),
        )
        return int(cur.lastrowid or 0)

    def record(self, run_id: int) -> ExportRecord:
        """The stored record, samples bit-for-bit as given (as float64); checksum verified."""
        op = f"read run {run_id}"
        with self.db.read(op) as conn:
            row = self.db.one(
                conn,
                "SELECT quantity, unit, sample_rate_hz, trigger_delay_s, metadata_json, source, n_samples,"
                " samples, samples_sha256 FROM runs WHERE id = ?",
                (run_id,), op, f"run {run_id}",
            )
        return self._record(run_id, *row)

    def _record(self, run_id: int, quantity: str, unit: str, rate: float, delay: float, meta_json: str,
                source: str, n: int, blob: bytes, sha: str) -> ExportRecord:
        op = f"read run {run_id}"
        try:
            values = decode_array(blob)
        except (zlib.error, ValueError, OSError) as err:
            raise StoreError(self.db.path, op, f"the stored samples are damaged ({err})") from None
        if values.dtype != np.float64 or values.shape != (n,) or sha256_of(values) != sha:
            raise StoreError(self.db.path, op, "the stored samples are damaged (size or checksum mismatch)")
        return ExportRecord(
            quantity=quantity,
            unit=unit,
            sample_rate_hz=rate,
            values=values,
            trigger_delay_s=delay,
            metadata=json.loads(meta_json),
            source=source,
        )

    def table(self, run_id: int) -> NDArray[Any] | None:
        """The PLC command table stored with the run (dtype and shape as given), or None."""
        op = f"read run {run_id} command table"
        with self.db.read(op) as conn:
            (blob,) = self.db.one(conn, "SELECT table_counts FROM runs WHERE id = ?", (run_id,), op, f"run {run_id}")
        if blob is None:
            return None
        try:
            return decode_array(blob)
        except (zlib.error, ValueError, OSError) as err:
            raise StoreError(self.db.path, op, f"the stored command table is damaged ({err})") from None

    def of_sweep(self, sweep_id: int) -> list[SweepRun]:
        """Every run of the sweep as a sweep-folder row, in point order (single before dual)."""
        op = f"read runs of sweep {sweep_id}"
        with self.db.read(op) as conn:
            self.db.exists(conn, "sweeps", sweep_id, op, f"sweep {sweep_id}")
            rows = conn.execute(
                "SELECT r.id, r.file_name, p.frequency_hz, p.command_pct, r.valves, r.periods,"
                " r.quantity, r.unit, r.sample_rate_hz, r.trigger_delay_s, r.metadata_json, r.source,"
                " r.n_samples, r.samples, r.samples_sha256"
                " FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ?"
                " ORDER BY p.idx, CASE r.valves WHEN 'single' THEN 0 ELSE 1 END",
                (sweep_id,),
            ).fetchall()
        return [
            SweepRun(name, f, c, valves, periods, self._record(rid, *rest))
            for rid, name, f, c, valves, periods, *rest in rows
        ]

    def ids(self) -> list[int]:
        with self.db.read("list runs") as conn:
            return [int(r[0]) for r in conn.execute("SELECT id FROM runs ORDER BY id")]
