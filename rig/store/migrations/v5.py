"""Schema v5: the rig's commissioning records (`rig commission`, docs/commissioning.md): every report, pass or
fail, with the model version it compared the valves against (0 = the baseline config).

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

VERSION = 5

SQL = """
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
