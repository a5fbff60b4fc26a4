"""Schema v1, the first: sweeps, their points, each point's single and dual run (samples as
compressed float64, their checksum, the PLC's command table), the measured and simulated
metrics of a point, and each sweep's own event record. The states' CHECK constraints are
built from the enums (rig.protocol), with the same text the hand-written v1 had.

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

from rig.protocol.runs import MetricKind, Valves
from rig.protocol.states import PointState, SweepState
from rig.store.migrations.common import APPLICATION_ID, check_in

VERSION = 1

SQL = f"""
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
