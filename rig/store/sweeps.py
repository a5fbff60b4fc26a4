"""Sweeps in the store: their rows and states along the table of rig.protocol.states, the crash
recovery of live sweeps, the reads of a whole sweep (full, lean, listed, its version), and the
import of a sweep folder as a finished sweep."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable
from typing import Any, cast

from rig.model.table import DEFAULT_PERIODS
from rig.protocol import states
from rig.protocol.events import LogKind
from rig.protocol.runs import VALVES
from rig.protocol.states import SWEEP_STATES, TERMINAL_SWEEP_STATES
from rig.store.connection import Database
from rig.store.encoding import command, dumps, finite, utc_now
from rig.store.errors import StoreError
from rig.store.eventlog import insert_event
from rig.store.points import insert_point, refused
from rig.store.records import PointRecord, SweepRecord, SweepRow, SweepSummary
from rig.store.runs import Runs, run_row
from rig.vibxpert.sweep_folder import SweepRun

_SWEEP_COLS = "id, label, state, state_reason, software_version, created_at, started_at, finished_at, updated_at"
_SWEEP_KEYS = ("id", "label", "state", "reason", "software_version", "created_at", "started_at", "finished_at",
               "updated_at")


def _sweep_row(row: tuple[Any, ...]) -> SweepRow:
    return cast(SweepRow, dict(zip(_SWEEP_KEYS, row)))


class Sweeps:
    def __init__(self, db: Database, runs: Runs):
        self.db = db
        self.runs = runs

    # ------------------------------------------------------------ writes

    def create(self, label: str, request: dict[str, Any], config: dict[str, Any], software_version: str,
               plc_identity: dict[str, Any], *, model_id: int | None = None,
               confirms_model_id: int | None = None) -> int:
        """A new sweep in state ``queued``, with JSON snapshots of request, config and PLC identity,
        and the model version its live simulation runs (and the one it confirms; rig.store.model_versions)."""
        row = (
            str(label),
            dumps(request, "request"),
            dumps(config, "config"),
            str(software_version),
            dumps(plc_identity, "PLC identity"),
        )
        with self.db.write("create sweep") as conn:
            sweep_id = self._insert(conn, *row, state=states.SWEEP_INITIAL)
            if model_id is not None or confirms_model_id is not None:
                conn.execute("UPDATE sweeps SET model_id = ?, confirms_model_id = ? WHERE id = ?",
                             (model_id, confirms_model_id, sweep_id))
            return sweep_id

    @staticmethod
    def _insert(conn: sqlite3.Connection, label: str, request_json: str, config_json: str, software_version: str,
                plc_json: str, state: str) -> int:
        now = utc_now()
        cur = conn.execute(
            "INSERT INTO sweeps (label, state, request_json, config_json, software_version, plc_identity_json,"
            " created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (label, state, request_json, config_json, software_version, plc_json, now, now),
        )
        sweep_id = int(cur.lastrowid or 0)
        insert_event(conn, sweep_id, LogKind.sweep_state, {"state": state, "previous": None, "reason": None}, now)
        return sweep_id

    def set_state(self, sweep_id: int, state: str, reason: str | None = None) -> None:
        """Move a sweep to ``state`` (logged as a ``sweep_state`` event).

        ``started_at`` is set when it first enters ``running``, ``finished_at``
        when it enters done/aborted/failed; those three are final.
        """
        if state not in SWEEP_STATES:
            raise ValueError(f"sweep state {state!r} is not one of {', '.join(SWEEP_STATES)}")
        op = f"set sweep {sweep_id} state to {state}"
        with self.db.write(op) as conn:
            (previous,) = self.db.one(conn, "SELECT state FROM sweeps WHERE id = ?", (sweep_id,), op,
                                      f"sweep {sweep_id}")
            if previous in TERMINAL_SWEEP_STATES:
                raise StoreError(self.db.path, op,
                                 f"sweep {sweep_id} is {previous}; a finished sweep cannot change state")
            if not states.sweep_may_go(previous, state):
                raise StoreError(self.db.path, op,
                                 refused("sweep", sweep_id, previous, state, states.SWEEP_TRANSITIONS))
            now = utc_now()
            terminal = ", ".join("?" * len(TERMINAL_SWEEP_STATES))
            conn.execute(
                "UPDATE sweeps SET state = ?, state_reason = ?, updated_at = ?,"
                " started_at = CASE WHEN ? = 'running' AND started_at IS NULL THEN ? ELSE started_at END,"
                f" finished_at = CASE WHEN ? IN ({terminal}) AND finished_at IS NULL"
                "   THEN ? ELSE finished_at END"
                " WHERE id = ?",
                (state, reason, now, state, now, state, *TERMINAL_SWEEP_STATES, now, sweep_id),
            )
            insert_event(conn, sweep_id, LogKind.sweep_state,
                         {"state": state, "previous": previous, "reason": reason}, now)

    def mark_interrupted_on_startup(self) -> list[int]:
        """Call once when the service starts: every sweep left in a live state (``queued``,
        ``running``, ``paused``: rig.protocol.states) by a stopped process becomes ``interrupted``,
        and its ``running`` points ``incomplete``; each with the reason.

        Returns the ids of the sweeps marked. Stored runs and metrics are kept as they are.
        """
        with self.db.write("mark interrupted sweeps") as conn:
            now = utc_now()
            live = states.LIVE_SWEEP_STATES
            rows = conn.execute(
                f"SELECT id, state FROM sweeps WHERE state IN ({', '.join('?' * len(live))}) ORDER BY id", live
            ).fetchall()
            for sweep_id, previous in rows:
                reason = f"the service stopped while the sweep was {previous}"
                conn.execute(
                    "UPDATE sweeps SET state = 'interrupted', state_reason = ?, updated_at = ? WHERE id = ?",
                    (reason, now, sweep_id),
                )
                insert_event(conn, sweep_id, LogKind.sweep_state,
                             {"state": "interrupted", "previous": previous, "reason": reason}, now)
                points = conn.execute(
                    "SELECT id, idx FROM points WHERE sweep_id = ? AND state = 'running' ORDER BY idx", (sweep_id,)
                ).fetchall()
                for point_id, idx in points:
                    have = [v for (v,) in conn.execute(
                        "SELECT valves FROM runs WHERE point_id = ? ORDER BY valves DESC", (point_id,)
                    )]
                    preason = f"interrupted by a service stop; runs stored: {', '.join(have) or 'none'}"
                    conn.execute(
                        "UPDATE points SET state = 'incomplete', state_reason = ?, updated_at = ? WHERE id = ?",
                        (preason, now, point_id),
                    )
                    insert_event(conn, sweep_id, LogKind.point_state,
                                 {"point_id": point_id, "index": idx, "state": "incomplete", "previous": "running",
                                  "reason": preason}, now)
            return [int(r[0]) for r in rows]

    def import_folder_runs(self, label: str, runs: Iterable[SweepRun], *, request: dict[str, Any],
                           config: dict[str, Any], software_version: str,
                           plc_identity: dict[str, Any] | None = None) -> int:
        """Create a finished (``done``) sweep from sweep-folder runs, in one transaction.

        Runs with the same (frequency, command) form a point, in order of first
        appearance. A point with both runs is ``done``; one with a single run is
        ``incomplete`` with the missing run as reason. Either the whole sweep
        is stored or nothing is.
        """
        runs = list(runs)
        if not runs:
            raise ValueError("a sweep folder with no runs cannot be imported")
        sweep_row = (
            str(label), dumps(request, "request"), dumps(config, "config"), str(software_version),
            dumps(plc_identity or {}, "PLC identity"),
        )
        points: dict[tuple[float, float], dict[str, dict[str, Any]]] = {}  # (f, c) -> valves -> run row
        for i, run in enumerate(runs):
            if not isinstance(run, SweepRun) or run.record is None:
                raise ValueError(f"run {i} must be a SweepRun with its record, got {type(run).__name__}")
            f = finite(run.frequency_hz, f"run {run.file}: frequency")
            if f <= 0:
                raise ValueError(f"run {run.file}: frequency {run.frequency_hz!r} Hz must be positive")
            key = (f, command(run.command_pct, f"run {run.file}: command"))
            periods = DEFAULT_PERIODS if run.periods is None else run.periods
            row = run_row(run.valves, run.record, run.file, None, periods)
            point = points.setdefault(key, {})
            if run.valves in point:
                raise ValueError(
                    f"run {run.file}: a second {run.valves} run for f = {key[0]:g} Hz, c = {key[1]:g} % "
                    f"(the first is {point[run.valves]['file_name']})"
                )
            point[run.valves] = row
        op = f"import sweep {label!r}"
        with self.db.write(op) as conn:
            sweep_id = self._insert(conn, *sweep_row, state="done")
            now = utc_now()
            for index, (key, by_valves) in enumerate(points.items()):
                point_id = insert_point(conn, sweep_id, index, *key, now)
                for row in by_valves.values():
                    self.runs.insert(conn, op, sweep_id, point_id, row)
                missing = [v for v in VALVES if v not in by_valves]
                state, reason = ("done", None) if not missing else ("incomplete", f"no {missing[0]} run")
                conn.execute(
                    "UPDATE points SET state = ?, state_reason = ? WHERE id = ?", (state, reason, point_id)
                )
            conn.execute(
                "UPDATE sweeps SET started_at = ?, finished_at = ?, updated_at = ? WHERE id = ?",
                (now, now, now, sweep_id),
            )
            insert_event(conn, sweep_id, LogKind.imported, {"runs": len(runs), "points": len(points)}, now)
            return sweep_id

    # ------------------------------------------------------------ reads

    def get(self, sweep_id: int, curves: bool = True) -> SweepRecord:
        """The sweep with its snapshots, points (index order), their runs (without samples) and metrics."""
        op = f"read sweep {sweep_id}"
        with self.db.read(op) as conn:
            sweep, by_id = self._sweep_and_points(conn, sweep_id, op)
            runs = conn.execute(
                "SELECT r.id, r.point_id, r.valves, r.file_name, r.quantity, r.unit, r.sample_rate_hz,"
                " r.trigger_delay_s, r.n_samples, r.periods, r.table_counts IS NOT NULL, r.created_at"
                " FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ? ORDER BY r.id",
                (sweep_id,),
            ).fetchall()
            metrics = conn.execute(
                f"SELECT m.point_id, m.kind, m.summary_json, {'m.curves_json' if curves else 'NULL'}, m.updated_at"
                " FROM metrics m JOIN points p ON p.id = m.point_id WHERE p.sweep_id = ?",
                (sweep_id,),
            ).fetchall()
        for rid, pid, valves, name, q, unit, rate, delay, n, periods, has_table, created in runs:
            by_id[pid]["runs"].append({
                "id": rid, "valves": valves, "file_name": name, "quantity": q, "unit": unit,
                "sample_rate_hz": rate, "trigger_delay_s": delay, "n_samples": n, "periods": periods,
                "has_table": bool(has_table), "created_at": created,
            })
        for pid, kind, s, c, updated in metrics:
            by_id[pid]["metrics"][kind] = {"summary": json.loads(s), "updated_at": updated}
            if curves:
                by_id[pid]["metrics"][kind]["curves"] = json.loads(c)
        sweep["points"] = list(by_id.values())
        return sweep

    def _sweep_and_points(self, conn: sqlite3.Connection, sweep_id: int,
                          op: str) -> tuple[SweepRecord, dict[int, PointRecord]]:
        """The sweep's row as a dict and its points by id (index order; runs and metrics empty)."""
        row = self.db.one(
            conn,
            f"SELECT {_SWEEP_COLS}, request_json, config_json, plc_identity_json FROM sweeps WHERE id = ?",
            (sweep_id,), op, f"sweep {sweep_id}",
        )
        points = conn.execute(
            "SELECT id, idx, frequency_hz, command_pct, state, state_reason, created_at, updated_at, target_json"
            " FROM points WHERE sweep_id = ? ORDER BY idx",
            (sweep_id,),
        ).fetchall()
        sweep = cast(SweepRecord, dict(_sweep_row(row[:9])))
        sweep["request"], sweep["config"], sweep["plc_identity"] = (json.loads(x) for x in row[9:])
        by_id: dict[int, PointRecord] = {}
        for pid, idx, f, c, state, reason, created, updated, target in points:
            by_id[pid] = {
                "id": pid, "index": idx, "frequency_hz": f, "command_pct": c, "state": state, "reason": reason,
                "created_at": created, "updated_at": updated, "runs": [], "metrics": {},
                "target": None if target is None else json.loads(target),
            }
        return sweep, by_id

    def outline(self, sweep_id: int) -> SweepRecord:
        """What the sweep resource shows (rig.api.views.sweep_view), read lean: ``get``'s record
        with each run's columns up to ``n_samples`` only and each metric's ``summary`` only. The
        columns after a large BLOB in a row (a run's ``created_at`` and ``periods`` after its
        samples, a metric's ``updated_at`` after its curves) cost a walk over the BLOB's overflow
        pages each, and the API rebuilds this after every commit of a live sweep."""
        op = f"read sweep {sweep_id}"
        with self.db.read(op) as conn:
            sweep, by_id = self._sweep_and_points(conn, sweep_id, op)
            runs = conn.execute(
                "SELECT r.id, r.point_id, r.valves, r.file_name, r.quantity, r.unit, r.sample_rate_hz,"
                " r.trigger_delay_s, r.n_samples"
                " FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ? ORDER BY r.id",
                (sweep_id,),
            ).fetchall()
            metrics = conn.execute(
                "SELECT m.point_id, m.kind, m.summary_json FROM metrics m JOIN points p ON p.id = m.point_id"
                " WHERE p.sweep_id = ?",
                (sweep_id,),
            ).fetchall()
        for rid, pid, valves, name, q, unit, rate, delay, n in runs:
            by_id[pid]["runs"].append({"id": rid, "valves": valves, "file_name": name, "quantity": q, "unit": unit,
                                       "sample_rate_hz": rate, "trigger_delay_s": delay, "n_samples": n})
        for pid, kind, summary in metrics:
            by_id[pid]["metrics"][kind] = {"summary": json.loads(summary)}
        sweep["points"] = list(by_id.values())
        return sweep

    def list(self) -> list[SweepSummary]:
        """Every sweep, newest first, with its point counts per state (``points``: {state: n})."""
        with self.db.read("list sweeps") as conn:
            rows = conn.execute(f"SELECT {_SWEEP_COLS} FROM sweeps ORDER BY id DESC").fetchall()
            counts = conn.execute("SELECT sweep_id, state, count(*) FROM points GROUP BY sweep_id, state").fetchall()
        per: dict[int, dict[str, int]] = {}
        for sid, state, n in counts:
            per.setdefault(sid, {})[state] = n
        out = []
        for r in rows:
            s = cast(SweepSummary, dict(_sweep_row(r)))
            s["points"] = per.get(s["id"], {})
            out.append(s)
        return out

    def version(self, sweep_id: int) -> str:
        """A short text that changes whenever anything stored for the sweep changes: its row,
        a point's state, a run, a metric or an event (every write touches one of these). Readers
        use it as a cache key and ETag; it costs a few index lookups, not a read of the sweep."""
        op = f"read version of sweep {sweep_id}"
        with self.db.read(op) as conn:
            row = self.db.one(
                conn,
                "SELECT s.updated_at,"
                " (SELECT count(*) || '/' || ifnull(max(updated_at), '') FROM points WHERE sweep_id = s.id),"
                " (SELECT count(*) FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = s.id),"
                " (SELECT max(m.updated_at) FROM metrics m JOIN points p ON p.id = m.point_id WHERE p.sweep_id = s.id),"
                " (SELECT max(id) FROM events WHERE sweep_id = s.id)"
                " FROM sweeps s WHERE s.id = ?",
                (sweep_id,), op, f"sweep {sweep_id}",
            )
        return "|".join(str(x) for x in row)
