"""The store's SQLite schema and its migrations (docs/store.md).

``MIGRATIONS[n]`` takes a database from schema version ``n`` to ``n + 1``; the
version is kept in ``PRAGMA user_version`` (0 = empty file). Migrations are
only ever appended: a released script is never edited, because databases in
the field were built by it.

``migrate`` applies every missing script in one transaction, so a database is
either at its old version or fully at the new one, never in between. A
database newer than this code, or an SQLite file that is not a rig store, is
refused with a ``StoreError`` and left untouched.
"""

from __future__ import annotations

import os
import sqlite3

# The states are rig.protocol.states' (one table with their transitions), the valve modes and metric
# kinds rig.protocol.runs'; re-exported here.
from rig.protocol.states import POINT_STATES as POINT_STATES
from rig.protocol.states import SWEEP_STATES as SWEEP_STATES
from rig.protocol.states import PointState as PointState
from rig.protocol.states import SweepState as SweepState
from rig.protocol.runs import METRIC_KINDS as METRIC_KINDS
from rig.protocol.runs import VALVES as VALVES
from rig.protocol.runs import MetricKind as MetricKind
from rig.protocol.runs import Valves as Valves
from rig.store.errors import StoreError

# "RIG1": marks the file as a rig store (PRAGMA application_id).
APPLICATION_ID = 0x52494731





def check_in(column: str, values) -> str:
    """``CHECK (column IN ('a', 'b'))`` for the values of an enum: the schema's constraint and the
    code's enum cannot drift apart. (The text is the same as the hand-written one of schema v1,
    so the released migration is unchanged.)"""
    return f"CHECK ({column} IN ({', '.join(repr(str(v.value if hasattr(v, 'value') else v)) for v in values)}))"

_V1 = f"""
PRAGMA application_id = {APPLICATION_ID};

CREATE TABLE sweeps (
    id                INTEGER PRIMARY KEY,
    label             TEXT NOT NULL,
    state             TEXT NOT NULL DEFAULT 'queued'
                      {check_in("state", SweepState)},
    state_reason      TEXT,
    request_json      TEXT NOT NULL,
    config_json       TEXT NOT NULL,
    software_version  TEXT NOT NULL,
    plc_identity_json TEXT NOT NULL,
    created_at        TEXT NOT NULL,
    started_at        TEXT,
    finished_at       TEXT,
    updated_at        TEXT NOT NULL
);

CREATE TABLE points (
    id           INTEGER PRIMARY KEY,
    sweep_id     INTEGER NOT NULL REFERENCES sweeps (id),
    idx          INTEGER NOT NULL CHECK (idx >= 0),
    frequency_hz REAL NOT NULL CHECK (frequency_hz > 0),
    command_pct  REAL NOT NULL,
    state        TEXT NOT NULL DEFAULT 'pending'
                 {check_in("state", PointState)},
    state_reason TEXT,
    created_at   TEXT NOT NULL,
    updated_at   TEXT NOT NULL,
    UNIQUE (sweep_id, idx)
);

CREATE TABLE runs (
    id              INTEGER PRIMARY KEY,
    point_id        INTEGER NOT NULL REFERENCES points (id),
    valves          TEXT NOT NULL {check_in("valves", Valves)},
    file_name       TEXT NOT NULL CHECK (length(file_name) > 0),
    quantity        TEXT NOT NULL CHECK (quantity IN ('acceleration', 'velocity', 'displacement')),
    unit            TEXT NOT NULL,
    sample_rate_hz  REAL NOT NULL CHECK (sample_rate_hz > 0),
    trigger_delay_s REAL NOT NULL,
    metadata_json   TEXT NOT NULL,
    source          TEXT NOT NULL,
    n_samples       INTEGER NOT NULL CHECK (n_samples > 0),
    samples         BLOB NOT NULL CHECK (length(samples) > 0),  -- zlib(.npy of float64)
    samples_sha256  TEXT NOT NULL,  -- of the uncompressed little-endian float64 bytes
    table_counts    BLOB,           -- zlib(.npy) of the PLC command table, or NULL
    created_at      TEXT NOT NULL,
    UNIQUE (point_id, valves)
);

CREATE TABLE metrics (
    point_id     INTEGER NOT NULL REFERENCES points (id),
    kind         TEXT NOT NULL {check_in("kind", MetricKind)},
    summary_json TEXT NOT NULL,
    curves_json  TEXT NOT NULL,
    updated_at   TEXT NOT NULL,
    PRIMARY KEY (point_id, kind)
);

CREATE TABLE events (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,  -- never reused: clients poll "after id"
    sweep_id     INTEGER NOT NULL REFERENCES sweeps (id),
    ts           TEXT NOT NULL,
    kind         TEXT NOT NULL,
    payload_json TEXT NOT NULL
);
"""

# v2: the spec's optional per-run period count (sweep.csv column `periods`),
# and an index for polling a sweep's events.
_V2 = """
ALTER TABLE runs ADD COLUMN periods INTEGER NOT NULL DEFAULT 8 CHECK (periods > 0);

CREATE INDEX events_by_sweep ON events (sweep_id, id);
"""

# v3 (issue 12): model versions. A version is a set of parameter values on top of the baseline
# config, immutable once stored (the triggers refuse any change); version 0 is the baseline
# itself. The active version is the newest row of model_activations (none: version 0). Each
# sweep records the version its live simulation ran and the version it confirms, if any.
_V3 = """
CREATE TABLE model_versions (
    id                 INTEGER PRIMARY KEY CHECK (id >= 0),
    label              TEXT NOT NULL,
    source             TEXT NOT NULL CHECK (source IN ('baseline', 'diagnosis', 'manual', 'file')),
    parameters_json    TEXT NOT NULL,  -- {parameter: value} on top of the baseline config
    baseline_json      TEXT NOT NULL,  -- the baseline's values when the version was made ({} for version 0)
    sweep_id           INTEGER REFERENCES sweeps (id),
    diagnosis_event_id INTEGER REFERENCES events (id),
    created_at         TEXT NOT NULL,
    created_by         TEXT NOT NULL,
    software_version   TEXT NOT NULL
);

CREATE TRIGGER model_versions_immutable BEFORE UPDATE ON model_versions
BEGIN
    SELECT RAISE(ABORT, 'model versions are immutable');
END;

CREATE TRIGGER model_versions_kept BEFORE DELETE ON model_versions
BEGIN
    SELECT RAISE(ABORT, 'model versions are kept for good');
END;

INSERT INTO model_versions (id, label, source, parameters_json, baseline_json, created_at, created_by, software_version)
VALUES (0, 'baseline', 'baseline', '{}', '{}', strftime('%Y-%m-%dT%H:%M:%f+00:00', 'now'), 'schema v3', 'schema v3');

CREATE TABLE model_activations (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    model_id     INTEGER NOT NULL REFERENCES model_versions (id),
    activated_at TEXT NOT NULL,
    activated_by TEXT NOT NULL
);

ALTER TABLE sweeps ADD COLUMN model_id INTEGER REFERENCES model_versions (id);
ALTER TABLE sweeps ADD COLUMN confirms_model_id INTEGER REFERENCES model_versions (id);
"""

# v4: the live event log (issue 14): every event the rig process publishes, in order, with or
# without a sweep (an e-stop while idle). The API processes tail it for their SSE listeners, so
# no in-memory bus crosses the process boundary. ``events`` stays each sweep's own record.
_V4 = """
CREATE TABLE stream (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,  -- never reused: SSE ids, clients resume "after id"
    ts           REAL NOT NULL,                      -- Unix time of the publication
    kind         TEXT NOT NULL,
    sweep_id     INTEGER,
    payload_json TEXT NOT NULL
);
"""

# v5: the rig's commissioning records (`rig commission`, docs/commissioning.md): every report, pass or
# fail, with the model version it compared the valves against (0 = the baseline config).
_V5 = """
CREATE TABLE commissioning (
    id               INTEGER PRIMARY KEY,
    plc              TEXT NOT NULL,
    started_at       TEXT NOT NULL,
    passed           INTEGER NOT NULL CHECK (passed IN (0, 1)),
    failed_stage     TEXT,
    model_version    INTEGER NOT NULL DEFAULT 0 REFERENCES model_versions (id),
    software_version TEXT NOT NULL,
    report_json      TEXT NOT NULL,
    created_at       TEXT NOT NULL
);
"""

# v6: an index that answers "when did this point's metrics last change" without reading the rows.
# metrics.updated_at comes after curves_json (~90 KB a point) in the row, so max(updated_at) read
# every curve's overflow pages: Store.sweep_version cost ~2 ms of CPU for 20 points, and the API
# revalidates it after every commit of a sweep.
_V6 = """
CREATE INDEX metrics_by_point_time ON metrics (point_id, updated_at);
"""

# v7 (issue 29): a point of a target-amplitude sweep keeps its target and how far its run got
# (JSON: target amplitude, valves, attempt, achieved, error, outcome); NULL for a command sweep's.
_V7 = """
ALTER TABLE points ADD COLUMN target_json TEXT CHECK (target_json IS NULL OR json_valid(target_json));
"""

MIGRATIONS: list[str] = [_V1, _V2, _V3, _V4, _V5, _V6, _V7]
SCHEMA_VERSION = len(MIGRATIONS)


def statements(script: str) -> list[str]:
    """Split an SQL script into complete statements (a trigger body stays whole)."""
    out, buf = [], ""
    for line in script.splitlines(keepends=True):
        buf += line
        if sqlite3.complete_statement(buf):
            if buf.strip():
                out.append(buf.strip())
            buf = ""
    if buf.strip():
        raise ValueError(f"incomplete SQL statement at the end of a migration: {buf.strip()[:60]!r}")
    return out


def read_version(conn: sqlite3.Connection) -> tuple[int, int, int]:
    """(user_version, application_id, number of schema objects) of an open database."""
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    app_id = conn.execute("PRAGMA application_id").fetchone()[0]
    n_objects = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
    return version, app_id, n_objects


def check_compatible(path: str | os.PathLike, version: int, app_id: int, n_objects: int) -> None:
    """Refuse a database this code must not touch."""
    if app_id not in (0, APPLICATION_ID) or (version == 0 and n_objects > 0):
        raise StoreError(path, "open", "the file is an SQLite database but not a rig store; it was left untouched")
    if version > SCHEMA_VERSION:
        raise StoreError(
            path,
            "open",
            f"the database has schema version {version}, newer than this rig software knows "
            f"(up to {SCHEMA_VERSION}); upgrade rig to use it. The file was left untouched",
        )


def migrate(conn: sqlite3.Connection, path: str | os.PathLike) -> tuple[int, int]:
    """Bring the database to SCHEMA_VERSION in one transaction; return (from, to).

    ``conn`` must be in autocommit mode (isolation_level=None). The write lock
    is taken before the version is read, so two processes opening the same
    file cannot both migrate it.
    """
    conn.execute("BEGIN IMMEDIATE")
    try:
        version, app_id, n_objects = read_version(conn)
        check_compatible(path, version, app_id, n_objects)
        for n in range(version, SCHEMA_VERSION):
            for stmt in statements(MIGRATIONS[n]):
                conn.execute(stmt)
            conn.execute(f"PRAGMA user_version = {n + 1}")
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise
    return version, SCHEMA_VERSION
