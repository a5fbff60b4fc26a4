"""Schema v2: the spec's optional per-run period count (sweep.csv column `periods`),
and an index for polling a sweep's events.

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

VERSION = 2

SQL = """
ALTER TABLE runs ADD COLUMN periods INTEGER NOT NULL DEFAULT 8 CHECK (periods > 0);

CREATE INDEX events_by_sweep ON events (sweep_id, id);
"""
