"""Schema v3: model versions. A version is a set of parameter values on top of the baseline
config, immutable once stored (the triggers refuse any change); version 0 is the baseline
itself. The active version is the newest row of model_activations (none: version 0). Each
sweep records the version its live simulation ran and the version it confirms, if any.

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

VERSION = 3

SQL = """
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
