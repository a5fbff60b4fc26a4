"""Points in the store: a sweep's (frequency, command) pairs, their states along the table of
rig.protocol.states, a target-amplitude point's target, and each point's measured and simulated
metrics."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Mapping
from typing import Any

from rig.protocol import states
from rig.protocol.events import LogKind
from rig.protocol.runs import METRIC_KINDS
from rig.protocol.states import POINT_STATES
from rig.store.connection import Database
from rig.store.encoding import command, dumps, finite, utc_now
from rig.store.errors import StoreError
from rig.store.eventlog import insert_event
from rig.store.records import PointRecord


def refused(what: str, ident: int, previous: str, state: str,
            table: Mapping[Any, tuple[Any, ...]]) -> str:
    """Why the table refuses ``previous`` -> ``state`` (rig.protocol.states)."""
    allowed = ", ".join(table[previous]) or "none: it is finished"
    return f"{what} {ident} is {previous} and cannot become {state} (from {previous} it may become: {allowed})"


def insert_point(conn: sqlite3.Connection, sweep_id: int, index: int, f: float, c: float, now: str) -> int:
    cur = conn.execute(
        "INSERT INTO points (sweep_id, idx, frequency_hz, command_pct, created_at, updated_at)"
        " VALUES (?, ?, ?, ?, ?, ?)",
        (sweep_id, index, f, c, now, now),
    )
    return int(cur.lastrowid or 0)


class Points:
    def __init__(self, db: Database):
        self.db = db

    def add(self, sweep_id: int, points: Iterable[tuple[float, float]], start_index: int = 0) -> list[int]:
        """Points (frequency_hz, command_pct) with indices from ``start_index``, in one transaction;
        ``index`` is unique within the sweep, and so is (frequency, command)."""
        start_index = int(start_index)
        if start_index < 0:
            raise ValueError(f"point index {start_index} must be >= 0")
        rows = []
        for f_in, c_in in points:
            f = finite(f_in, "frequency")
            if f <= 0:
                raise ValueError(f"frequency {f_in!r} Hz must be positive")
            rows.append((f, command(c_in, "command")))
        if not rows:
            return []
        last = start_index + len(rows) - 1
        op = f"add point {start_index} to sweep {sweep_id}" if len(rows) == 1 else (
            f"add points {start_index}–{last} to sweep {sweep_id}"
        )
        path = self.db.path
        with self.db.write(op) as conn:
            self.db.exists(conn, "sweeps", sweep_id, op, f"sweep {sweep_id}")
            taken = {idx: (f, c) for idx, f, c in conn.execute(
                "SELECT idx, frequency_hz, command_pct FROM points WHERE sweep_id = ?", (sweep_id,)
            )}
            by_key = {fc: idx for idx, fc in taken.items()}
            now, ids = utc_now(), []
            for index, (f, c) in enumerate(rows, start_index):
                if index in taken:
                    raise StoreError(path, op, f"sweep {sweep_id} already has a point {index}")
                if (f, c) in by_key:
                    # A sweep folder holds one single and one dual run per (f, c):
                    # a repeated point could not be exported.
                    raise StoreError(
                        path, op, f"sweep {sweep_id} already has point {by_key[(f, c)]} at f = {f:g} Hz, c = {c:g} %"
                    )
                ids.append(insert_point(conn, sweep_id, index, f, c, now))
                taken[index] = (f, c)
                by_key[(f, c)] = index
            return ids

    def set_state(self, point_id: int, state: str, reason: str | None = None) -> None:
        """Move a point to ``state`` (logged as a ``point_state`` event). ``failed`` and
        ``incomplete`` need a reason."""
        if state not in POINT_STATES:
            raise ValueError(f"point state {state!r} is not one of {', '.join(POINT_STATES)}")
        if state in states.POINT_REASON_REQUIRED and not (reason and str(reason).strip()):
            raise ValueError(f"a point that is {state} needs a reason")
        op = f"set point {point_id} state to {state}"
        with self.db.write(op) as conn:
            sweep_id, idx, previous = self.db.one(
                conn, "SELECT sweep_id, idx, state FROM points WHERE id = ?", (point_id,), op, f"point {point_id}"
            )
            if not states.point_may_go(previous, state):
                raise StoreError(self.db.path, op,
                                 refused("point", point_id, previous, state, states.POINT_TRANSITIONS))
            now = utc_now()
            conn.execute(
                "UPDATE points SET state = ?, state_reason = ?, updated_at = ? WHERE id = ?",
                (state, reason, now, point_id),
            )
            insert_event(conn, sweep_id, LogKind.point_state,
                         {"point_id": point_id, "index": idx, "state": state, "previous": previous, "reason": reason},
                         now)

    def set_target(self, point_id: int, target: dict[str, Any]) -> None:
        """A target-amplitude sweep's record of this point (rig.sweep.targets): its target, and once
        measured what it achieved. Replaces the previous record."""
        t = dumps(target, "point target")
        op = f"set the target of point {point_id}"
        with self.db.write(op) as conn:
            self.db.exists(conn, "points", point_id, op, f"point {point_id}")
            conn.execute("UPDATE points SET target_json = ?, updated_at = ? WHERE id = ?", (t, utc_now(), point_id))

    def set_metrics(self, point_id: int, kind: str, summary: dict[str, Any], curves: dict[str, Any]) -> None:
        """Store (or replace) a point's measured or simulated metrics, e.g.
        ``PointMetrics.summary()`` and ``.curves()``."""
        if kind not in METRIC_KINDS:
            raise ValueError(f"metrics kind {kind!r} is not one of {', '.join(METRIC_KINDS)}")
        s, c = dumps(summary, "metrics summary"), dumps(curves, "metrics curves")
        op = f"set {kind} metrics of point {point_id}"
        with self.db.write(op) as conn:
            self.db.exists(conn, "points", point_id, op, f"point {point_id}")
            conn.execute(
                "INSERT INTO metrics (point_id, kind, summary_json, curves_json, updated_at) VALUES (?, ?, ?, ?, ?)"
                " ON CONFLICT (point_id, kind) DO UPDATE SET summary_json = excluded.summary_json,"
                " curves_json = excluded.curves_json, updated_at = excluded.updated_at",
                (point_id, kind, s, c, utc_now()),
            )

    def version(self, sweep_id: int, index: int) -> str:
        """What ``Sweeps.version`` is for a sweep, for one point: it changes whenever the point's
        row, its runs or its metrics change (not with the rest of the sweep, its events included)."""
        op = f"read version of point {index} of sweep {sweep_id}"
        with self.db.read(op) as conn:
            self.db.exists(conn, "sweeps", sweep_id, op, f"sweep {sweep_id}")
            row = self.db.one(
                conn,
                "SELECT p.updated_at,"
                " (SELECT count(*) || '/' || ifnull(max(id), '') FROM runs WHERE point_id = p.id),"
                " (SELECT count(*) || '/' || ifnull(max(updated_at), '') FROM metrics WHERE point_id = p.id)"
                " FROM points p WHERE p.sweep_id = ? AND p.idx = ?",
                (sweep_id, int(index)), op, f"point {index} in sweep {sweep_id}",
            )
        return "|".join(str(x) for x in row)

    def get(self, sweep_id: int, index: int) -> PointRecord:
        """One point of the sweep with its runs (without samples) and its metrics with curves."""
        op = f"read point {index} of sweep {sweep_id}"
        with self.db.read(op) as conn:
            self.db.exists(conn, "sweeps", sweep_id, op, f"sweep {sweep_id}")
            pid, idx, f, c, state, reason, created, updated = self.db.one(
                conn,
                "SELECT id, idx, frequency_hz, command_pct, state, state_reason, created_at, updated_at"
                " FROM points WHERE sweep_id = ? AND idx = ?",
                (sweep_id, int(index)), op, f"point {index} in sweep {sweep_id}",
            )
            runs = conn.execute(
                "SELECT id, valves, file_name, quantity, unit, sample_rate_hz, trigger_delay_s, n_samples, periods,"
                " table_counts IS NOT NULL, created_at FROM runs WHERE point_id = ? ORDER BY id", (pid,),
            ).fetchall()
            metrics = conn.execute(
                "SELECT kind, summary_json, curves_json, updated_at FROM metrics WHERE point_id = ?", (pid,)
            ).fetchall()
        return {
            "id": pid, "index": idx, "frequency_hz": f, "command_pct": c, "state": state, "reason": reason,
            "created_at": created, "updated_at": updated,
            "runs": [{"id": rid, "valves": v, "file_name": name, "quantity": q, "unit": unit, "sample_rate_hz": rate,
                      "trigger_delay_s": delay, "n_samples": n, "periods": periods, "has_table": bool(ht),
                      "created_at": rc} for rid, v, name, q, unit, rate, delay, n, periods, ht, rc in runs],
            "metrics": {kind: {"summary": json.loads(sj), "curves": json.loads(cj), "updated_at": mu}
                        for kind, sj, cj, mu in metrics},
        }
