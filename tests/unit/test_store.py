"""The sweep store (rig/store): schema, migrations, durability, round trips, failure modes."""

from __future__ import annotations

import sqlite3
import threading
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from rig.errors import RigError
from rig.model.metrics import Harmonics, point_metrics
from rig.store import SCHEMA_VERSION, FolderRun, NotFoundError, Store, StoreError
from rig.store import schema
from rig.store.encoding import decode_array, encode_array
from rig.vibxpert.record import ExportRecord

ROOT = Path(__file__).resolve().parents[2]


def record(seed: int = 0, n: int = 4096, **kw) -> ExportRecord:
    values = np.random.default_rng(seed).normal(scale=3.0, size=n)
    args = dict(
        quantity="acceleration",
        unit="g",
        sample_rate_hz=2560.0,
        values=values,
        trigger_delay_s=0.00125,
        metadata={"Device": "VIB 5.325;SN 54-0417", "Comment": f"seed={seed} µ²"},
        source=f"/data/run{seed}.txt",
    )
    args.update(kw)
    return ExportRecord(**args)


def bits(a: np.ndarray) -> np.ndarray:
    """The raw bit patterns, so -0.0 != 0.0 and NaN payloads count."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_same_record(got: ExportRecord, want: ExportRecord) -> None:
    assert got.values.dtype == np.float64
    assert np.array_equal(bits(got.values), bits(want.values))
    assert (got.quantity, got.unit, got.sample_rate_hz, got.trigger_delay_s, got.metadata, got.source) == (
        want.quantity,
        want.unit,
        want.sample_rate_hz,
        want.trigger_delay_s,
        want.metadata,
        want.source,
    )


def new_sweep(store: Store, label: str = "s") -> int:
    return store.create_sweep(
        label,
        request={"frequencies_hz": [5, 10], "commands_pct": [20]},
        config={"plc": {"host": "192.168.0.1", "rack": 0}, "periods": 8},
        software_version="0.1.0",
        plc_identity={"module": "CPU 315-2 PN/DP", "serial": "S C-X4U421302009"},
    )


def counts(path: Path) -> dict[str, int]:
    conn = sqlite3.connect(path)
    try:
        return {t: conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in ("sweeps", "points", "runs", "metrics", "events")}
    finally:
        conn.close()


@pytest.fixture
def db(tmp_path) -> Path:
    return tmp_path / "rig.db"


@pytest.fixture
def store(db):
    s = Store(db)
    yield s
    s.close()


# ---------------------------------------------------------------- schema and versioning


def test_new_database_is_wal_full_sync_with_current_schema(store, db):
    assert store.migrated_from == 0
    conn = sqlite3.connect(db)
    try:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # persistent in the file
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == len(schema.MIGRATIONS)
        assert conn.execute("PRAGMA application_id").fetchone()[0] == schema.APPLICATION_ID
    finally:
        conn.close()
    assert store._conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    assert store._conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert store.integrity_check()


def test_v1_database_is_migrated_on_open_and_keeps_its_data(db):
    samples = np.linspace(-1.0, 1.0, 1000)
    conn = sqlite3.connect(db, isolation_level=None)
    for stmt in schema.statements(schema.MIGRATIONS[0]):
        conn.execute(stmt)
    conn.execute("PRAGMA user_version = 1")
    ts = "2025-01-10T14:32:05.000000+00:00"
    conn.execute(
        "INSERT INTO sweeps (label, request_json, config_json, software_version, plc_identity_json, created_at,"
        " updated_at) VALUES ('old', '{}', '{\"a\": 1}', '0.0.1', '{}', ?, ?)",
        (ts, ts),
    )
    conn.execute(
        "INSERT INTO points (sweep_id, idx, frequency_hz, command_pct, created_at, updated_at)"
        " VALUES (1, 0, 5.0, 20.0, ?, ?)",
        (ts, ts),
    )
    import hashlib

    conn.execute(
        "INSERT INTO runs (point_id, valves, file_name, quantity, unit, sample_rate_hz, trigger_delay_s,"
        " metadata_json, source, n_samples, samples, samples_sha256, created_at)"
        " VALUES (1, 'single', 'a.txt', 'displacement', 'mm', 1000.0, 0.0, '{}', 'x', ?, ?, ?, ?)",
        (samples.size, encode_array(samples), hashlib.sha256(samples.tobytes()).hexdigest(), ts),
    )
    conn.close()
    with pytest.raises(sqlite3.OperationalError):  # v1 has no per-run periods
        sqlite3.connect(db).execute("SELECT periods FROM runs").fetchall()

    with Store(db) as store:
        assert store.migrated_from == 1
        sweep = store.get_sweep(1)
        assert sweep["label"] == "old" and sweep["config"] == {"a": 1}
        assert sweep["points"][0]["runs"][0]["periods"] == 8  # the spec's default for migrated runs
        assert np.array_equal(store.get_run_record(1).values, samples)
        rid = store.add_run(1, "dual", record(1), "b.txt", periods=16)
        assert store.get_sweep(1)["points"][0]["runs"][1]["periods"] == 16
        assert store.integrity_check(samples=True)
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    names = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'index'")}
    assert "events_by_sweep" in names
    conn.close()
    assert rid == 2


def test_database_newer_than_the_code_is_refused_untouched(db):
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE future (x)")
    conn.execute(f"PRAGMA application_id = {schema.APPLICATION_ID}")
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.commit()
    conn.close()
    before = db.read_bytes()
    with pytest.raises(StoreError) as exc:
        Store(db)
    msg = str(exc.value)
    assert str(db) in msg and "newer" in msg and f"version {SCHEMA_VERSION + 1}" in msg
    assert isinstance(exc.value, RigError)
    assert db.read_bytes() == before  # not even switched to WAL
    assert not Path(f"{db}-wal").exists()


def test_foreign_files_are_refused(tmp_path):
    other = tmp_path / "other.db"
    conn = sqlite3.connect(other)
    conn.execute("CREATE TABLE customers (name)")
    conn.commit()
    conn.close()
    with pytest.raises(StoreError, match="not a rig store") as exc:
        Store(other)
    assert str(other) in str(exc.value)
    text = tmp_path / "notes.db"
    text.write_text("this is not a database, just some notes " * 100)
    with pytest.raises(StoreError, match="not an SQLite database") as exc:
        Store(text)
    assert str(text) in str(exc.value) and exc.value.operation == "open"


def test_statements_keeps_trigger_bodies_whole():
    script = "CREATE TABLE a (x);\nCREATE TRIGGER t AFTER INSERT ON a BEGIN\n  SELECT 1;\n  SELECT 2;\nEND;\n"
    assert len(schema.statements(script)) == 2
    with pytest.raises(ValueError):
        schema.statements("CREATE TABLE a (x)")


# ---------------------------------------------------------------- runs


def test_raw_samples_round_trip_bit_exact_and_compressed(store, db):
    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 5.0, 20.0)
    special = np.array([0.0, -0.0, 5e-324, -1.7976931348623157e308, np.inf, -np.inf, np.nan, 1 / 3])
    rec = record(7, values=np.concatenate([special, np.random.default_rng(7).normal(size=5000)]))
    table = np.array([[0, 27648, -27648], [1, -1, 13824]], dtype=np.int16)
    rid = store.add_run(pid, "single", rec, "0001_f5_c20_single.txt", table)
    got = store.get_run_record(rid)
    assert_same_record(got, rec)
    t = store.get_run_table(rid)
    assert t.dtype == np.int16 and t.shape == (2, 3) and np.array_equal(t, table)

    # float32 input is stored exactly (as float64); a smooth signal compresses.
    smooth = (np.sin(np.arange(20000) / 50.0) * 1000).round().astype(np.float32)
    rid2 = store.add_run(pid, "dual", record(8, values=smooth, quantity="displacement", unit="µm"), "b.txt")
    got2 = store.get_run_record(rid2)
    assert np.array_equal(got2.values, smooth.astype(np.float64)) and got2.quantity == "displacement"
    assert store.get_run_table(rid2) is None
    conn = sqlite3.connect(db)
    size = conn.execute("SELECT length(samples) FROM runs WHERE id = ?", (rid2,)).fetchone()[0]
    conn.close()
    assert size < smooth.size * 8 / 2

    # Survives a reopen, too.
    store.close()
    with Store(db) as again:
        assert_same_record(again.get_run_record(rid), rec)


def test_run_rules(store):
    sid = new_sweep(store)
    p0 = store.add_point(sid, 0, 5.0, 20.0)
    p1 = store.add_point(sid, 1, 10.0, 20.0)
    store.add_run(p0, "single", record(1), "Run1.txt")
    with pytest.raises(StoreError, match="already has a single run"):
        store.add_run(p0, "single", record(2), "other.txt")
    with pytest.raises(StoreError, match="already has a run file named 'Run1.txt'"):
        store.add_run(p1, "single", record(3), "run1.TXT")  # case-insensitive file systems
    with pytest.raises(StoreError, match="already has a point 1"):
        store.add_point(sid, 1, 20.0, 20.0)
    with pytest.raises(StoreError, match="there is no point 999"):
        store.add_run(999, "dual", record(4), "x.txt")
    for bad in ("", "../x.txt", "a/b.txt", "a\\b.txt", "sweep.csv", "SWEEP.CSV", "a\nb"):
        with pytest.raises(ValueError):
            store.add_run(p1, "dual", record(5), bad)
    with pytest.raises(ValueError, match="valves"):
        store.add_run(p1, "both", record(5), "x.txt")
    for lossy in (np.array([2**53 + 1], dtype=np.int64), np.array([1 + 2j]), np.array(["1.0"])):
        with pytest.raises(ValueError, match="without loss"):
            store.add_run(p1, "dual", record(5, values=lossy), "x.txt")
    if np.finfo(np.longdouble).nmant > 52:  # extended precision on this platform
        with pytest.raises(ValueError, match="without loss"):
            store.add_run(p1, "dual", record(5, values=np.array([1, 3], dtype=np.longdouble) / 3), "x.txt")
    with pytest.raises(ValueError, match="non-empty"):
        store.add_run(p1, "dual", record(5, values=np.array([])), "x.txt")
    with pytest.raises(ValueError, match="periods"):
        store.add_run(p1, "dual", record(5), "x.txt", periods=0)
    with pytest.raises(ValueError, match="frequency"):
        store.add_point(sid, 2, 0.0, 20.0)
    with pytest.raises(ValueError, match="finite"):
        store.add_point(sid, 2, 5.0, float("nan"))
    assert counts(store.path)["runs"] == 1
    assert [len(p["runs"]) for p in store.get_sweep(sid)["points"]] == [1, 0]


def test_damaged_samples_are_detected(store, db):
    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 5.0, 20.0)
    rid = store.add_run(pid, "single", record(1), "a.txt")
    assert store.integrity_check(samples=True)
    tampered = record(1).values.copy()
    tampered[100] += 1e-12
    store._conn.execute("UPDATE runs SET samples = ? WHERE id = ?", (encode_array(tampered), rid))
    with pytest.raises(StoreError, match="damaged") as exc:
        store.get_run_record(rid)
    assert str(db) in str(exc.value)
    assert store.integrity_check()  # the file itself is sound ...
    problems = store.integrity_problems(samples=True)  # ... but the samples are not what was stored
    assert len(problems) == 1 and f"run {rid}" in problems[0]


def test_encode_array_is_lossless_for_dtypes_and_shapes():
    for a in (np.arange(7, dtype=np.int16), np.eye(3), np.array([], dtype=np.float32), np.array([1.5, np.nan])):
        b = decode_array(encode_array(a))
        assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(b, a, equal_nan=a.dtype.kind == "f")


# ---------------------------------------------------------------- sweeps, points, metrics, events


def test_sweep_snapshot_and_states(store):
    sid = new_sweep(store, "night run")
    s = store.get_sweep(sid)
    assert s["label"] == "night run" and s["state"] == "queued" and s["started_at"] is None
    assert s["request"] == {"frequencies_hz": [5, 10], "commands_pct": [20]}
    assert s["config"]["plc"] == {"host": "192.168.0.1", "rack": 0}
    assert s["plc_identity"]["module"] == "CPU 315-2 PN/DP" and s["software_version"] == "0.1.0"
    created = datetime.fromisoformat(s["created_at"])
    assert created.tzinfo is not None and created.utcoffset().total_seconds() == 0
    assert abs((datetime.now(timezone.utc) - created).total_seconds()) < 60

    store.set_sweep_state(sid, "running")
    started = store.get_sweep(sid)["started_at"]
    assert started is not None
    store.set_sweep_state(sid, "paused", "operator")
    store.set_sweep_state(sid, "running")
    assert store.get_sweep(sid)["started_at"] == started  # first start is kept
    store.set_sweep_state(sid, "failed", "PLC stopped responding")
    s = store.get_sweep(sid)
    assert (s["state"], s["reason"]) == ("failed", "PLC stopped responding") and s["finished_at"] >= started
    with pytest.raises(StoreError, match="finished sweep cannot change"):
        store.set_sweep_state(sid, "running")
    with pytest.raises(ValueError):
        store.set_sweep_state(sid, "finished")
    with pytest.raises(StoreError, match="no sweep 42"):
        store.set_sweep_state(42, "running")
    states = [e["payload"]["state"] for e in store.events(sid) if e["kind"] == "sweep_state"]
    assert states == ["queued", "running", "paused", "running", "failed"]

    pid = store.add_point(sid, 0, 5.0, 20.0)
    store.set_point_state(pid, "running")
    with pytest.raises(ValueError, match="needs a reason"):
        store.set_point_state(pid, "incomplete")
    store.set_point_state(pid, "incomplete", "no dual run: VIBXPERT timed out")
    p = store.get_sweep(sid)["points"][0]
    assert (p["state"], p["reason"]) == ("incomplete", "no dual run: VIBXPERT timed out")
    assert store.list_sweeps()[0]["points"] == {"incomplete": 1}


def test_metrics_round_trip(store):
    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 20.0, 100.0)
    single = Harmonics(20.0, np.array([1e-3 + 0.2e-3j, 0.1e-3j, 0, 0.02e-3]))
    dual = Harmonics(20.0, np.array([1.6e-3 - 0.1e-3j, 0.05e-3, 0.01e-3j, 0]))
    pm = point_metrics(single, dual)
    store.set_metrics(pid, "measured", pm.summary(), pm.curves())
    sim = point_metrics(single, dual.scaled(1.1))
    store.set_metrics(pid, "simulated", {"improvement": np.float64(1.0)}, {})
    store.set_metrics(pid, "simulated", sim.summary(), sim.curves())  # replaces
    m = store.get_sweep(sid)["points"][0]["metrics"]
    assert m["measured"]["summary"] == pm.summary()  # exact: JSON keeps every float digit
    assert m["measured"]["curves"] == pm.curves()
    assert m["simulated"]["summary"] == sim.summary() and m["simulated"]["summary"] != pm.summary()
    assert "curves" not in store.get_sweep(sid, curves=False)["points"][0]["metrics"]["measured"]
    with pytest.raises(ValueError):
        store.set_metrics(pid, "guessed", {}, {})
    with pytest.raises(ValueError, match="JSON"):
        store.set_metrics(pid, "measured", {"bad": object()}, {})
    assert store.get_sweep(sid)["points"][0]["metrics"]["measured"]["summary"] == pm.summary()


def test_event_log(store):
    a, b = new_sweep(store, "a"), new_sweep(store, "b")
    e1 = store.log_event(a, "point_started", {"index": 0, "f": 5.0})
    e2 = store.log_event(b, "note", {"text": "hello"})
    e3 = store.log_event(a, "warning", {"text": "valve 2 current low", "values": np.array([1.5, 2.0])})
    assert e1 < e2 < e3
    evs = store.events(a)
    assert [e["kind"] for e in evs] == ["sweep_state", "point_started", "warning"]
    assert evs[-1]["payload"] == {"text": "valve 2 current low", "values": [1.5, 2.0]}
    assert [e["id"] for e in store.events(a, after_id=e1)] == [e3]
    assert store.events(a, after_id=e3) == []
    assert len(store.events(a, limit=1)) == 1
    with pytest.raises(StoreError, match="no sweep 99"):
        store.log_event(99, "x", {})


def test_concurrent_threads(store):
    sid = new_sweep(store)
    errors = []

    def writer(k):
        try:
            for i in range(40):
                store.log_event(sid, "tick", {"thread": k, "i": i})
                store.get_sweep(sid)
        except Exception as err:  # pragma: no cover - reported below
            errors.append(err)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    ticks = [e for e in store.events(sid) if e["kind"] == "tick"]
    assert len(ticks) == 160
    assert {(e["payload"]["thread"], e["payload"]["i"]) for e in ticks} == {(k, i) for k in range(4) for i in range(40)}
    ids = [e["id"] for e in ticks]
    assert ids == sorted(ids) and len(set(ids)) == 160


def test_closed_store_refuses(db):
    s = Store(db)
    s.close()
    s.close()
    with pytest.raises(StoreError, match="closed"):
        s.list_sweeps()


# ---------------------------------------------------------------- restart and crash safety


def test_sweeps_left_running_show_as_interrupted_after_restart(db):
    with Store(db) as s:
        running = new_sweep(s, "running")
        s.set_sweep_state(running, "running")
        p0 = s.add_point(running, 0, 5.0, 20.0)
        s.set_point_state(p0, "running")
        s.add_run(p0, "single", record(1), "0001.txt")
        s.add_run(p0, "dual", record(2), "0002.txt")
        s.set_point_state(p0, "done")
        p1 = s.add_point(running, 1, 10.0, 20.0)
        s.set_point_state(p1, "running")
        s.add_run(p1, "single", record(3), "0003.txt")
        paused = new_sweep(s, "paused")
        s.set_sweep_state(paused, "running")
        s.set_sweep_state(paused, "paused")
        done = new_sweep(s, "done")
        s.set_sweep_state(done, "running")
        s.set_sweep_state(done, "done")
        queued = new_sweep(s, "queued")
    # "Restart": a new Store on the same file. Opening alone changes nothing.
    with Store(db) as s:
        assert {x["id"]: x["state"] for x in s.list_sweeps()} == {
            running: "running", paused: "paused", done: "done", queued: "queued"
        }
        # queued too: a sweep left queued by a crash during the simulator's warm-up (issue 28)
        assert s.mark_interrupted_on_startup() == [running, paused, queued]
        assert s.mark_interrupted_on_startup() == []
        states = {x["id"]: (x["state"], x["reason"]) for x in s.list_sweeps()}
        assert states[running] == ("interrupted", "the service stopped while the sweep was running")
        assert states[paused][0] == "interrupted" and "paused" in states[paused][1]
        assert states[queued] == ("interrupted", "the service stopped while the sweep was queued")
        assert states[done][0] == "done"
        pts = s.get_sweep(running)["points"]
        assert pts[0]["state"] == "done"
        assert pts[1]["state"] == "incomplete" and pts[1]["reason"].endswith("runs stored: single")
        assert_same_record(s.get_run_record(pts[1]["runs"][0]["id"]), record(3))
        assert s.events(running)[-1]["payload"]["state"] == "incomplete"
        with pytest.raises(StoreError, match="finished sweep cannot change"):
            s.set_sweep_state(running, "running")  # interrupted is terminal (rig.protocol.states)


def test_write_refused_by_sqlite_as_read_only_gives_store_error_and_no_rows(store):
    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 5.0, 20.0)
    before = counts(store.path)
    store._conn.execute("PRAGMA query_only = ON")  # SQLite answers SQLITE_READONLY to every write
    with pytest.raises(StoreError) as exc:
        store.add_run(pid, "single", record(1), "a.txt")
    err = exc.value
    assert err.sqlite_error == "SQLITE_READONLY" and err.operation == "add single run to point 1"
    assert str(store.path) in str(err) and "read-only" in str(err) and "nothing" in str(err)
    store._conn.execute("PRAGMA query_only = OFF")
    assert counts(store.path) == before
    store.add_run(pid, "single", record(1), "a.txt")


def _cap_pages(store: Store, extra: int) -> None:
    n = store._conn.execute("PRAGMA page_count").fetchone()[0]
    assert store._conn.execute(f"PRAGMA max_page_count = {n + extra}").fetchone()[0] == n + extra


def test_full_disk_on_add_run_gives_store_error_and_no_partial_row(store):
    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 5.0, 20.0)
    store.set_point_state(pid, "running")
    before = counts(store.path)
    _cap_pages(store, 4)  # a 1 MB incompressible run needs ~250 pages
    big = record(1, n=125_000)
    with pytest.raises(StoreError) as exc:
        store.add_run(pid, "single", big, "0001_single.txt")
    err = exc.value
    assert err.sqlite_error == "SQLITE_FULL" and "disk is full" in str(err) and str(store.path) in str(err)
    assert "add single run to point" in str(err)
    assert counts(store.path) == before
    assert store.get_sweep(sid)["points"][0]["runs"] == []
    assert store.integrity_check()
    # Space freed: the same call succeeds and stores the run whole.
    store._conn.execute("PRAGMA max_page_count = 1073741823")
    rid = store.add_run(pid, "single", big, "0001_single.txt")
    assert_same_record(store.get_run_record(rid), big)


def test_full_disk_on_import_stores_no_part_of_the_sweep(store):
    old = new_sweep(store, "existing")
    before = counts(store.path)
    runs = [
        FolderRun(f"{i:04d}.txt", 5.0 + i // 2, 20.0, ("single", "dual")[i % 2], 8, record(i, n=20000))
        for i in range(12)
    ]
    _cap_pages(store, 200)  # room for a few runs, not for twelve
    with pytest.raises(StoreError, match="disk is full") as exc:
        store.import_sweep("folder", runs, request={}, config={}, software_version="t")
    assert exc.value.operation == "import sweep 'folder'"
    assert counts(store.path) == before
    assert [x["id"] for x in store.list_sweeps()] == [old]
    assert store.integrity_check()


# ---------------------------------------------------------------- sweep folder round trip


def stored_sweep(store: Store) -> tuple[int, dict[str, ExportRecord]]:
    """A sweep of three points, the second without its dual run; runs stored dual first."""
    sid = new_sweep(store)
    recs = {}
    for i, (f, c) in enumerate([(5.0, 20.0), (12.5, 100.0), (20.0, 50.0)]):
        pid = store.add_point(sid, i, f, c)
        for valves in ("dual", "single"):
            if i == 1 and valves == "dual":
                continue
            name = f"{2 * i + (valves == 'dual') + 1:04d}_f{f:g}_c{c:g}_{valves}.txt"
            recs[name] = record(10 * i + len(valves), unit="m/s²")
            store.add_run(pid, valves, recs[name], name, periods=12 if i == 2 else 8)
    return sid, recs


MANIFEST_ROWS = [
    ("0001_f5_c20_single.txt", 5.0, 20.0, "single", 8),
    ("0002_f5_c20_dual.txt", 5.0, 20.0, "dual", 8),
    ("0003_f12.5_c100_single.txt", 12.5, 100.0, "single", 8),
    ("0005_f20_c50_single.txt", 20.0, 50.0, "single", 12),
    ("0006_f20_c50_dual.txt", 20.0, 50.0, "dual", 12),
]


def rows(runs) -> list[tuple]:
    return [(r.file, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in runs]


def test_export_runs_and_import_round_trip(store):
    sid, recs = stored_sweep(store)
    exported = store.sweep_runs(sid)
    assert rows(exported) == MANIFEST_ROWS  # point order, single before dual
    for r in exported:
        assert_same_record(r.record, recs[r.file])

    new = store.import_sweep(
        "imported", exported, request={"import": "/data/sweep"}, config={"x": 1}, software_version="0.1.0"
    )
    s = store.get_sweep(new)
    assert s["state"] == "done" and s["finished_at"] and s["request"] == {"import": "/data/sweep"}
    assert [(p["index"], p["frequency_hz"], p["command_pct"], p["state"], p["reason"]) for p in s["points"]] == [
        (0, 5.0, 20.0, "done", None),
        (1, 12.5, 100.0, "incomplete", "no dual run"),  # reported, not dropped
        (2, 20.0, 50.0, "done", None),
    ]
    again = store.sweep_runs(new)
    assert rows(again) == MANIFEST_ROWS
    for a, b in zip(again, exported):
        assert_same_record(a.record, b.record)
    assert store.events(new)[-1]["kind"] == "imported"


def test_add_points_is_one_transaction_and_missing_rows_are_not_found(store):
    sid = new_sweep(store)
    assert store.add_points(sid, [(5.0, 20.0), (10.0, 20.0)]) == [1, 2]
    before = counts(store.path)
    with pytest.raises(StoreError, match="already has point 0 at f = 5 Hz"):
        store.add_points(sid, [(20.0, 20.0), (30.0, 20.0), (5.0, 20.0)], start_index=2)
    with pytest.raises(ValueError, match="finite"):
        store.add_points(sid, [(20.0, 20.0), (float("inf"), 20.0)], start_index=2)
    assert counts(store.path) == before
    assert [p["index"] for p in store.get_sweep(sid)["points"]] == [0, 1]
    for call in (lambda: store.get_sweep(7), lambda: store.get_run_record(7), lambda: store.set_point_state(7, "done"),
                 lambda: store.events(7), lambda: store.add_points(7, [(1.0, 1.0)])):
        with pytest.raises(NotFoundError, match="there is no (sweep|run|point) 7"):
            call()


def test_sweeps_stay_exportable(store):
    """A sweep folder holds one single and one dual run per (f, c), with unique plain file names."""
    sid, _ = stored_sweep(store)
    with pytest.raises(StoreError, match="already has point 0 at f = 5 Hz, c = 20 %"):
        store.add_point(sid, 3, 5.0, 20.0)
    with pytest.raises(ValueError, match="0–100"):
        store.add_point(sid, 3, 5.0, 120.0)
    exported = store.sweep_runs(sid)
    before = counts(store.path)
    dup_name = [exported[0], FolderRun("0001_F5_C20_SINGLE.TXT", 7.0, 20.0, "dual", 8, record(1))]
    with pytest.raises(StoreError, match="already has a run file named"):
        store.import_sweep("dup", dup_name, request={}, config={}, software_version="t")
    dup_run = [exported[0], FolderRun("other.txt", 5.0, 20.0, "single", 8, record(1))]
    with pytest.raises(ValueError, match="a second single run for f = 5 Hz"):
        store.import_sweep("dup", dup_run, request={}, config={}, software_version="t")
    with pytest.raises(ValueError):
        store.import_sweep("empty", [], request={}, config={}, software_version="t")
    assert counts(store.path) == before


def test_rig_export_writes_a_folder_that_reads_back(store, tmp_path, capsys):
    from rig.cli import main
    from rig.store.folders import import_folder
    from rig.vibxpert.sweep_folder import read_sweep

    sid, recs = stored_sweep(store)
    store.close()
    out = tmp_path / "exports" / "sweep1"
    assert main(["export", str(sid), str(out), "--db", str(store.path)]) == 0
    assert f"5 runs of 3 points written to {out}" in capsys.readouterr().out
    sweep = read_sweep(out)
    assert [(r.file, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in sweep.runs] == MANIFEST_ROWS
    for r in sweep.runs:
        np.testing.assert_array_equal(r.record.values, recs[r.file].values)  # 17 digits, m/s²: exact
        assert r.record.trigger_delay_s == pytest.approx(recs[r.file].trigger_delay_s, rel=1e-9)
    assert sorted(p.name for p in out.iterdir()) == sorted([*recs, "sweep.csv"])
    assert [p.name for p in out.parent.iterdir()] == ["sweep1"]  # no temporary folder left

    # Never overwrite, never create a store by mistake; errors are one line, exit 2.
    assert main(["export", str(sid), str(out), "--db", str(store.path)]) == 2
    assert "is not an empty folder" in capsys.readouterr().err
    assert main(["export", "99", str(tmp_path / "x"), "--db", str(store.path)]) == 2
    assert "there is no sweep 99" in capsys.readouterr().err and not (tmp_path / "x").exists()
    missing = tmp_path / "typo.db"
    assert main(["export", str(sid), str(tmp_path / "y"), "--db", str(missing)]) == 2
    assert f"store {missing}" in capsys.readouterr().err and not missing.exists()

    with Store(store.path) as s:
        new = import_folder(s, out)
        assert rows(s.sweep_runs(new)) == MANIFEST_ROWS
        got = s.get_sweep(new)
        assert got["label"] == "sweep1" and got["request"]["import_folder"] == str(out.resolve())
        assert [p["state"] for p in got["points"]] == ["done", "incomplete", "done"]


def test_failed_export_leaves_no_folder(store, tmp_path):
    from rig.store.folders import export_sweep

    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 5.0, 20.0)
    store.add_run(pid, "single", record(1, unit="m/s²"), "0001.txt")
    store.add_run(pid, "dual", record(2, unit="furlong/fortnight²"), "0002.txt")  # the writer cannot write it
    out = tmp_path / "out"
    with pytest.raises(StoreError, match="nothing was written") as exc:
        export_sweep(store, sid, out)
    assert exc.value.operation == f"export sweep {sid} to {out}"
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith("rig.db")] == []  # no temporary folder


@pytest.mark.parametrize("umask", [0o022, 0o000])
def test_an_export_is_as_private_as_the_store(store, tmp_path, capsys, umask):
    """``rig export`` writes from a 0600 store: the folder it makes is 0700 and every file in it 0600,
    whatever the umask (files were 0644 before)."""
    import os
    import stat

    from rig.cli import main

    sid = new_sweep(store)
    pid = store.add_point(sid, 0, 5.0, 20.0)
    store.add_run(pid, "single", record(1), "0001.txt")
    store.add_run(pid, "dual", record(2), "0002.txt")
    out = tmp_path / "exports" / "sweep"
    old = os.umask(umask)
    try:
        assert main(["export", str(sid), str(out), "--db", str(store.path)]) == 0, capsys.readouterr().err
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()}
    assert modes == {"0001.txt": 0o600, "0002.txt": 0o600, "sweep.csv": 0o600}


# ---------------------------------------------------------------- issue 14: enums, readers


def test_the_schema_checks_are_the_enums(tmp_path):
    """Every enum member is accepted by the file's own CHECK constraints and a foreign value is
    refused by SQLite itself (not only by the Python checks): the two cannot drift apart."""
    import sqlite3

    from rig.store.schema import PointState, SweepState

    path = tmp_path / "enums.db"
    Store(path).close()
    conn = sqlite3.connect(path)
    now = "2025-01-01T00:00:00+00:00"
    try:
        for state in SweepState:
            conn.execute("INSERT INTO sweeps (label, state, request_json, config_json, software_version,"
                         " plc_identity_json, created_at, updated_at) VALUES ('x', ?, '{}', '{}', 'v', '{}', ?, ?)",
                         (state.value, now, now))
        for i, state in enumerate(PointState):
            conn.execute("INSERT INTO points (sweep_id, idx, frequency_hz, command_pct, state, created_at, updated_at)"
                         " VALUES (1, ?, 10, 50, ?, ?, ?)", (i, state.value, now, now))
        with pytest.raises(sqlite3.IntegrityError, match="CHECK"):
            conn.execute("UPDATE sweeps SET state = 'exploded' WHERE id = 1")
        with pytest.raises(sqlite3.IntegrityError, match="CHECK"):
            conn.execute("UPDATE points SET state = 'exploded' WHERE id = 1")
    finally:
        conn.close()


def test_a_read_only_store_reads_beside_the_writer_and_never_writes(tmp_path):
    path = tmp_path / "ro.db"
    writer = Store(path)
    sid = writer.create_sweep("s", {}, {}, "v", {})
    writer.add_points(sid, [(10.0, 50.0)])
    reader = Store(path, readonly=True)
    try:
        v1 = reader.sweep_version(sid)
        assert reader.get_sweep(sid)["label"] == "s"
        writer.set_sweep_state(sid, "running")  # the writer goes on while the reader is open
        assert reader.get_sweep(sid)["state"] == "running"
        assert reader.sweep_version(sid) != v1
        with pytest.raises(StoreError, match="read-only"):
            reader.log_event(sid, "note", {})
        with pytest.raises(StoreError, match="read-only"):
            reader.mark_interrupted_on_startup()
    finally:
        reader.close()
        writer.close()
    assert Store(path).get_sweep(sid)["state"] == "running"  # nothing was changed by the reader


def test_a_read_only_open_creates_and_migrates_nothing(tmp_path):
    import sqlite3

    missing = tmp_path / "none.db"
    with pytest.raises(StoreError, match="no database file"):
        Store(missing, readonly=True)
    assert not missing.exists()
    old = tmp_path / "v1.db"
    conn = sqlite3.connect(old)
    from rig.store import schema

    for stmt in schema.statements(schema.MIGRATIONS[0]):
        conn.execute(stmt)
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()
    with pytest.raises(StoreError, match="schema version 1"):
        Store(old, readonly=True)
    conn = sqlite3.connect(old)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 1  # left as it was
    conn.close()


def test_a_point_version_follows_that_point_only(tmp_path):
    """The cache key of a point's resource: it changes with the point's state, runs and metrics,
    and not with another point's progress or the sweep's events."""
    with Store(tmp_path / "pv.db") as store:
        sid = store.create_sweep("s", {}, {}, "v", {})
        p0, p1 = store.add_points(sid, [(10.0, 50.0), (20.0, 50.0)])
        seen = [store.point_version(sid, 0)]

        def changed() -> bool:
            v = store.point_version(sid, 0)
            new = v not in seen
            seen.append(v)
            return new

        store.log_event(sid, "note", {"n": 1})
        store.set_point_state(p1, "running")
        store.add_run(p1, "single", record(1), "other.txt")
        assert not changed()
        store.set_point_state(p0, "running")
        assert changed()
        store.add_run(p0, "single", record(2), "a.txt")
        assert changed()
        store.set_metrics(p0, "measured", {"a": 1}, {})
        assert changed()
        store.set_metrics(p0, "measured", {"a": 2}, {})  # replaced: same count, a later time
        assert changed()
        with pytest.raises(NotFoundError, match="point 5 in sweep"):
            store.point_version(sid, 5)
        with pytest.raises(NotFoundError, match="sweep 99"):
            store.point_version(99, 0)


def test_the_lean_outline_shows_what_the_full_read_shows(tmp_path):
    """The sweep resource is built from ``sweep_outline`` (columns before the BLOBs only): the view
    made from it equals the one made from the full ``get_sweep``, and the versions read the
    metrics' times from the v6 index, not from the rows behind the curves."""
    from rig.api.views import sweep_view

    with Store(tmp_path / "outline.db") as store:
        sid = store.create_sweep("s", {"periods": 8}, {}, "v", {})
        p0, p1, _ = store.add_points(sid, [(10.0, 50.0), (20.0, 50.0), (30.0, 60.0)])
        store.set_sweep_state(sid, "running")
        for pid in (p0, p1):
            store.set_point_state(pid, "running")
            store.add_run(pid, "single", record(pid), f"s{pid}.txt", np.arange(8, dtype=np.int16))
            store.set_metrics(pid, "measured", {"amp_single_mm": 0.1 * pid, "improvement": 1.5}, {"t_s": [0.0] * 400})
        store.add_run(p0, "dual", record(9), "d.txt")
        store.set_point_state(p0, "done")
        full, lean = store.get_sweep(sid, curves=False), store.sweep_outline(sid)
        assert sweep_view(lean, 0.001, None) == sweep_view(full, 0.001, None)
        assert [[r["valves"] for r in p["runs"]] for p in lean["points"]] == [["single", "dual"], ["single"], []]
        plan = " ".join(str(r) for r in store.db.connection("plan").execute(
            "EXPLAIN QUERY PLAN SELECT max(updated_at) FROM metrics WHERE point_id = ?", (p0,)).fetchall())
        assert "COVERING INDEX metrics_by_point_time" in plan
