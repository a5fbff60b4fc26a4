"""Schema v4: the live event log: every event the rig process publishes, in order, with or
without a sweep (an e-stop while idle). The API processes tail it for their SSE listeners, so
no in-memory bus crosses the process boundary. ``events`` stays each sweep's own record.

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

VERSION = 4

SQL = """
CREATE TABLE stream (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,  -- never reused: SSE ids, clients resume "after id"
    ts           REAL NOT NULL,                      -- Unix time of the publication
    kind         TEXT NOT NULL,
    sweep_id     INTEGER,
    payload_json TEXT NOT NULL
);
"""
