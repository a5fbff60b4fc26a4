"""Upgrading the store from every old schema version (rig/store/migrations, docs/store.md): a
database built with the migrations up to version k, with rows in every table version k has, is
opened by the store; the rows survive as they were, the columns added later have their
defaults, the store reads them, and the schema is then exactly a fresh database's.

Unit tier: SQLite files in tmp_path only."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from rig.store import SCHEMA_VERSION, Store, schema
from rig.store import migrations
from rig.store.encoding import encode_array
from rig.store.model_versions import list_versions

TS = "2025-01-10T14:32:05.000000+00:00"
SAMPLES = np.linspace(-1.0, 1.0, 500)


def _build(path: Path, version: int) -> sqlite3.Connection:
    conn = sqlite3.connect(path, isolation_level=None)
    assert schema.migrate(conn, path, target=version) == (0, version)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == version
    return conn


def _fill(conn: sqlite3.Connection, version: int) -> set[str]:
    """Rows in every table that schema ``version`` has; returns the tables written."""
    blob, sha = encode_array(SAMPLES), hashlib.sha256(SAMPLES.tobytes()).hexdigest()
    conn.execute("BEGIN")
    conn.execute("INSERT INTO sweeps (label, state, request_json, config_json, software_version, plc_identity_json,"
                 " created_at, updated_at) VALUES ('old', 'done', '{}', '{\"a\": 1}', '0.0.1', '{}', ?, ?)", (TS, TS))
    conn.execute("INSERT INTO points (sweep_id, idx, frequency_hz, command_pct, state, created_at, updated_at)"
                 " VALUES (1, 0, 5.0, 20.0, 'done', ?, ?)", (TS, TS))
    run = ("INSERT INTO runs (point_id, valves, file_name, quantity, unit, sample_rate_hz, trigger_delay_s,"
           " metadata_json, source, n_samples, samples, samples_sha256, created_at{}) VALUES"
           " (1, ?, ?, 'displacement', 'mm', 1000.0, 0.0, '{{}}', 'x', ?, ?, ?, ?{})")
    conn.execute(run.format("", ""), ("single", "a.txt", SAMPLES.size, blob, sha, TS))
    if version >= 2:  # the per-run period count
        conn.execute(run.format(", periods", ", 16"), ("dual", "b.txt", SAMPLES.size, blob, sha, TS))
    conn.execute("INSERT INTO metrics (point_id, kind, summary_json, curves_json, updated_at)"
                 " VALUES (1, 'measured', '{\"amp_single_mm\": 0.4}', '{\"t_s\": [0, 1]}', ?)", (TS,))
    conn.execute("INSERT INTO events (sweep_id, ts, kind, payload_json) VALUES (1, ?, 'sweep_state', ?)",
                 (TS, json.dumps({"state": "done", "previous": "running", "reason": None})))
    tables = {"sweeps", "points", "runs", "metrics", "events"}
    if version >= 3:  # model versions
        conn.execute("INSERT INTO model_versions (id, label, source, parameters_json, baseline_json, created_at,"
                     " created_by, software_version) VALUES (1, 'fit', 'manual', '{\"zeta\": 0.3}', '{}', ?, 'me', '0.1')",
                     (TS,))
        conn.execute("INSERT INTO model_activations (model_id, activated_at, activated_by) VALUES (1, ?, 'me')", (TS,))
        conn.execute("UPDATE sweeps SET model_id = 1 WHERE id = 1")
        tables |= {"model_versions", "model_activations"}
    if version >= 4:  # the live event log
        conn.execute("INSERT INTO stream (ts, kind, sweep_id, payload_json) VALUES (1.5, 'estop', NULL, '{\"sweep_id\": null}')")
        tables.add("stream")
    if version >= 5:  # commissioning records
        conn.execute("INSERT INTO commissioning (plc, started_at, passed, failed_stage, model_version, software_version,"
                     " report_json, created_at) VALUES ('10.0.0.1', ?, 1, NULL, 0, '0.1', '{}', ?)", (TS, TS))
        tables.add("commissioning")
    if version >= 7:  # a point's target
        conn.execute("UPDATE points SET target_json = '{\"amplitude_mm\": 0.4}' WHERE id = 1")
    conn.execute("COMMIT")
    return tables


def _rows(conn: sqlite3.Connection, tables: set[str]) -> dict[str, tuple[list[str], list[tuple]]]:
    out = {}
    for t in sorted(tables):
        cols = [r[1] for r in conn.execute(f"PRAGMA table_info({t})")]
        out[t] = (cols, conn.execute(f"SELECT {', '.join(cols)} FROM {t} ORDER BY rowid").fetchall())
    return out


def _schema(path: Path) -> dict:
    conn = sqlite3.connect(path)
    try:
        objects = conn.execute("SELECT type, name, tbl_name, sql FROM sqlite_master"
                               " WHERE name NOT LIKE 'sqlite_%' ORDER BY type, name").fetchall()
        columns = {name: conn.execute(f"PRAGMA table_info({name})").fetchall()
                   for kind, name, _, _ in objects if kind == "table"}
        pragmas = {p: conn.execute(f"PRAGMA {p}").fetchone()[0] for p in ("user_version", "application_id")}
        return {"objects": objects, "columns": columns, "pragmas": pragmas}
    finally:
        conn.close()


def _tables(path: Path) -> set[str]:
    conn = sqlite3.connect(path)
    try:
        return {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'"
                                           " AND name NOT LIKE 'sqlite_%'")}
    finally:
        conn.close()


@pytest.fixture
def fresh(tmp_path) -> dict:
    Store(tmp_path / "fresh.db").close()
    return _schema(tmp_path / "fresh.db")


@pytest.mark.parametrize("version", range(1, SCHEMA_VERSION))
def test_an_old_database_is_upgraded_with_its_rows_and_ends_like_a_fresh_one(tmp_path, fresh, version):
    db = tmp_path / f"v{version}.db"
    conn = _build(db, version)
    tables = _fill(conn, version)
    assert tables == _tables(db), "the filler must write a row in every table of the version"
    before = _rows(conn, tables)
    conn.close()

    with Store(db) as store:
        assert store.migrated_from == version
        sweep = store.get_sweep(1)
        assert sweep["label"] == "old" and sweep["state"] == "done" and sweep["config"] == {"a": 1}
        point = sweep["points"][0]
        assert (point["frequency_hz"], point["command_pct"], point["state"]) == (5.0, 20.0, "done")
        assert point["metrics"]["measured"]["summary"] == {"amp_single_mm": 0.4}
        assert point["target"] == ({"amplitude_mm": 0.4} if version >= 7 else None)
        runs = {r["valves"]: r for r in point["runs"]}
        assert runs["single"]["periods"] == 8  # the spec's default for a run older than v2's column
        if version >= 2:
            assert runs["dual"]["periods"] == 16
        for r in runs.values():
            assert np.array_equal(store.get_run_record(r["id"]).values, SAMPLES)
        assert [e["kind"] for e in store.events(1)] == ["sweep_state"]
        versions = {v.id: v for v in list_versions(store)}
        assert 0 in versions  # the baseline, made by v3 however old the file
        if version >= 3:
            assert versions[1].parameters == {"zeta": 0.3}
        assert [e.kind for e in store.stream_after(0)] == (["estop"] if version >= 4 else [])
        assert store.integrity_check(samples=True)
        # the upgraded store takes new rows like any other
        sid = store.create_sweep("new", {}, {}, "test", {})
        store.add_points(sid, [(10.0, 30.0)])

    conn = sqlite3.connect(db)
    try:
        after = _rows(conn, tables)
        for t, (cols, rows) in before.items():
            kept = conn.execute(f"SELECT {', '.join(cols)} FROM {t} ORDER BY rowid").fetchall()
            assert kept[:len(rows)] == rows, f"rows of {t} changed by the upgrade from v{version}"
            assert set(cols) <= set(after[t][0])
    finally:
        conn.close()
    assert _schema(db) == fresh


def test_every_version_has_its_module_with_a_reason(fresh):
    assert len(migrations.SCRIPTS) == SCHEMA_VERSION == fresh["pragmas"]["user_version"]
    assert schema.MIGRATIONS == list(migrations.SCRIPTS)
    for n, module in enumerate(migrations._MODULES, 1):
        assert module.VERSION == n and module.__name__.endswith(f".v{n}")
        doc = (module.__doc__ or "").strip()
        assert doc.startswith(f"Schema v{n}") and len(doc.split()) >= 12, f"v{n} must say why it was made"


def test_each_version_changes_the_schema(tmp_path):
    seen = []
    for version in range(1, SCHEMA_VERSION + 1):
        db = tmp_path / f"s{version}.db"
        _build(db, version).close()
        objects = _schema(db)
        objects["pragmas"] = {}
        assert objects not in seen, f"v{version} changes nothing"
        seen.append(objects)


def test_the_filler_covers_every_table_of_the_current_schema(tmp_path):
    db = tmp_path / "now.db"
    conn = _build(db, SCHEMA_VERSION)
    try:
        assert _fill(conn, SCHEMA_VERSION) == _tables(db)
    finally:
        conn.close()


def test_a_migration_to_an_unknown_version_is_refused(tmp_path):
    conn = sqlite3.connect(tmp_path / "x.db", isolation_level=None)
    try:
        with pytest.raises(ValueError, match="schema version"):
            schema.migrate(conn, tmp_path / "x.db", target=SCHEMA_VERSION + 1)
        assert conn.execute("PRAGMA user_version").fetchone()[0] == 0
    finally:
        conn.close()


def test_an_empty_file_is_built_like_a_fresh_store(tmp_path, fresh):
    db = tmp_path / "empty.db"
    sqlite3.connect(db).close()
    with Store(db) as store:
        assert store.migrated_from == 0
    assert _schema(db) == fresh
