"""Events in the store: each sweep's own record (table ``events``, kept for good) and the live
event log the API processes tail (table ``stream``, pruned to its retention; docs/store.md)."""

from __future__ import annotations

import json
import sqlite3
import time
from typing import Any

from rig.store.connection import Database
from rig.store.encoding import dumps, utc_now
from rig.store.records import EventRecord, StreamEvent

# The live event log's retention (``stream``, docs/store.md): the last STREAM_KEEP_EVENTS events,
# none older than STREAM_KEEP_S, pruned every STREAM_PRUNE_EVERY appends. Each sweep's own
# record (``events``) is kept for good; ``stream`` only carries events to the API processes, whose
# SSE clients resume from at most the last 10,000 (rig.sweep.events.EventBus history).
STREAM_KEEP_EVENTS = 50_000
STREAM_KEEP_S = 30 * 86400.0
STREAM_PRUNE_EVERY = 1000


def insert_event(conn: sqlite3.Connection, sweep_id: int, kind: str, payload: dict[str, Any], ts: str) -> int:
    """Append to the sweep's record inside the caller's transaction; returns the event's id."""
    cur = conn.execute(
        "INSERT INTO events (sweep_id, ts, kind, payload_json) VALUES (?, ?, ?, ?)",
        (sweep_id, ts, kind, dumps(payload, "event payload")),
    )
    return int(cur.lastrowid or 0)


class SweepEvents:
    """Each sweep's own record."""

    def __init__(self, db: Database):
        self.db = db

    def log(self, sweep_id: int, kind: str, payload: dict[str, Any]) -> int:
        """Append an event to the sweep's log; returns its id (ids only increase)."""
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"event kind {kind!r} must be a non-empty string")
        dumps(payload, "event payload")  # refuse a bad payload before taking the write lock
        op = f"log {kind} event of sweep {sweep_id}"
        with self.db.write(op) as conn:
            self.db.exists(conn, "sweeps", sweep_id, op, f"sweep {sweep_id}")
            return insert_event(conn, sweep_id, kind, payload, utc_now())

    def after(self, sweep_id: int, after_id: int = 0, limit: int | None = None) -> list[EventRecord]:
        """The sweep's events with id > ``after_id``, oldest first."""
        op = f"read events of sweep {sweep_id}"
        with self.db.read(op) as conn:
            self.db.exists(conn, "sweeps", sweep_id, op, f"sweep {sweep_id}")
            rows = conn.execute(
                "SELECT id, ts, kind, payload_json FROM events WHERE sweep_id = ? AND id > ? ORDER BY id LIMIT ?",
                (sweep_id, int(after_id), -1 if limit is None else int(limit)),
            ).fetchall()
        return [{"id": i, "sweep_id": sweep_id, "ts": ts, "kind": k, "payload": json.loads(p)} for i, ts, k, p in rows]

    def last(self, sweep_id: int, kind: str) -> EventRecord | None:
        """The sweep's latest event of ``kind`` (e.g. its latest diagnosis), or None."""
        op = f"read the last {kind} event of sweep {sweep_id}"
        with self.db.read(op) as conn:
            row = conn.execute(
                "SELECT id, ts, payload_json FROM events WHERE sweep_id = ? AND kind = ? ORDER BY id DESC LIMIT 1",
                (sweep_id, kind),
            ).fetchone()
        if row is None:
            return None
        return {"id": row[0], "sweep_id": sweep_id, "ts": row[1], "kind": kind, "payload": json.loads(row[2])}


class Stream:
    """The live event log."""

    def __init__(self, db: Database):
        self.db = db

    def append(self, kind: str, sweep_id: int | None, payload: dict[str, Any]) -> tuple[int, float]:
        """Append a published event to the live log; returns its id and time (ids only increase)."""
        text = dumps(payload, "event payload")
        ts = time.time()
        with self.db.write(f"log the live {kind} event") as conn:
            cur = conn.execute("INSERT INTO stream (ts, kind, sweep_id, payload_json) VALUES (?, ?, ?, ?)",
                               (ts, kind, sweep_id, text))
            ev_id = int(cur.lastrowid or 0)
            if ev_id % STREAM_PRUNE_EVERY == 0:  # the retention (docs/store.md), in the same transaction
                conn.execute("DELETE FROM stream WHERE id <= ? OR ts < ?",
                             (ev_id - STREAM_KEEP_EVENTS, ts - STREAM_KEEP_S))
            return ev_id, ts

    def after(self, after_id: int = 0, limit: int = 1000) -> list[StreamEvent]:
        """The live events with id > ``after_id``, oldest first: (id, ts, kind, payload)."""
        with self.db.read("read the live event log") as conn:
            rows = conn.execute("SELECT id, ts, kind, payload_json FROM stream WHERE id > ? ORDER BY id LIMIT ?",
                                (int(after_id), int(limit))).fetchall()
        return [StreamEvent(i, ts, k, json.loads(p)) for i, ts, k, p in rows]

    def last_id(self) -> int:
        with self.db.read("read the live event log") as conn:
            return int(conn.execute("SELECT ifnull(max(id), 0) FROM stream").fetchone()[0])
