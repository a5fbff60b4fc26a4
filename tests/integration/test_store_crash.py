"""The store under a SIGKILL inside a transaction, and on a file the OS makes read-only: each case
runs a child process (or chattr), so it is not in tests/unit/test_store.py, whose helpers it uses."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.store import Store, StoreError
from tests.unit.test_store import ROOT, bits, counts, new_sweep, record


@pytest.fixture
def db(tmp_path) -> Path:
    return tmp_path / "rig.db"


# The writer processes here are killed with SIGKILL while a transaction is
# open: a hook on the store's run insert prints "inside" after the KILL_AT-th
# run row was inserted (not yet committed) and then waits. A tiny page cache
# makes SQLite spill the uncommitted pages into the WAL file before the kill,
# so recovery must really tell committed from uncommitted frames.
CHILD_PRELUDE = """
import sys, time
import numpy as np
from rig.store import FolderRun, Store
from rig.store import runs as store_module
from rig.vibxpert.record import ExportRecord

KILL_AT = int(sys.argv[2])
_insert_run = store_module.Runs.insert
inserted = 0


def hooked(self, *args):
    global inserted
    rid = _insert_run(self, *args)
    inserted += 1
    if inserted == KILL_AT:
        print("inside", rid, flush=True)
        time.sleep(60)
    return rid


store_module.Runs.insert = hooked
s = Store(sys.argv[1])
s._conn.execute("PRAGMA cache_size = 8")
"""

CHILD_POINTS = CHILD_PRELUDE + """
sid = s.create_sweep("crash", {}, {}, "test", {})
s.set_sweep_state(sid, "running")
i = 0
while True:
    pid = s.add_point(sid, i, 1.0 + i, 50.0)
    s.set_point_state(pid, "running")
    for k, valves in enumerate(("single", "dual")):
        values = np.random.default_rng(2 * i + k).normal(size=20000)
        rec = ExportRecord("acceleration", "g", 2560.0, values, source=f"{i}/{valves}")
        rid = s.add_run(pid, valves, rec, f"{i:04d}_{valves}.txt")
        print("run", rid, flush=True)
    s.set_point_state(pid, "done")
    i += 1
"""

CHILD_IMPORTS = CHILD_PRELUDE + """
j = 0
while True:
    runs = [
        FolderRun(f"{i:04d}.txt", 5.0 + i // 2, 20.0, ("single", "dual")[i % 2], 8,
                  ExportRecord("velocity", "mm/s", 1000.0, np.random.default_rng(100 * j + i).normal(size=20000)))
        for i in range(10)
    ]
    sid = s.import_sweep(f"import {j}", runs, request={}, config={}, software_version="test")
    print("sweep", sid, flush=True)
    j += 1
"""


def kill_inside_transaction(code: str, db: Path, kill_at: int) -> tuple[list[list[str]], int]:
    """Run a writer until it holds an open transaction with its ``kill_at``-th run, then SIGKILL it.

    Returns the lines it printed (what it saw committed) and the id of the
    uncommitted run.
    """
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(db), str(kill_at)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )
    lines = []
    try:
        while True:
            line = proc.stdout.readline()
            if not line:
                pytest.fail(f"writer exited early: {proc.stderr.read()}")
            if line.startswith("inside"):
                uncommitted = int(line.split()[1])
                break
            lines.append(line.split())
        assert Path(f"{db}-wal").stat().st_size > 0
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return lines, uncommitted


def test_sigkill_mid_sweep_loses_no_committed_run(db):
    n = 20000
    reported, uncommitted = kill_inside_transaction(CHILD_POINTS, db, kill_at=31)
    committed = [int(line[1]) for line in reported]
    assert len(committed) == 30
    with Store(db) as s:
        assert s.integrity_check(samples=True)
        (sweep,) = s.list_sweeps()
        assert sweep["state"] == "running"
        stored = {r["id"]: (p["index"], r) for p in s.get_sweep(sweep["id"])["points"] for r in p["runs"]}
        # Exactly the committed runs are there: none lost, none half-written.
        assert sorted(stored) == committed and uncommitted not in stored
        for rid, (index, r) in stored.items():
            k = ("single", "dual").index(r["valves"])
            want = np.random.default_rng(2 * index + k).normal(size=n)
            assert r["n_samples"] == n and r["file_name"] == f"{index:04d}_{r['valves']}.txt"
            assert np.array_equal(bits(s.get_run_record(rid).values), bits(want))
        assert s.mark_interrupted_on_startup() == [sweep["id"]]
        points = s.get_sweep(sweep["id"])["points"]
        assert [p["state"] for p in points] == ["done"] * 15 + ["incomplete"]
        assert points[-1]["reason"].endswith("runs stored: none")
        # The store takes new data after the crash.
        pid = s.add_point(sweep["id"], len(points), 99.0, 50.0)
        s.add_run(pid, "single", record(1), "after.txt")
        assert s.integrity_check()


def test_sigkill_during_import_leaves_whole_sweeps_only(db):
    reported, _ = kill_inside_transaction(CHILD_IMPORTS, db, kill_at=25)  # in the 3rd import, 5 runs in
    assert [int(line[1]) for line in reported] == [1, 2]
    with Store(db) as s:
        assert s.integrity_check(samples=True)
        assert sorted(x["id"] for x in s.list_sweeps()) == [1, 2]
        for sid in (1, 2):
            full = s.get_sweep(sid)
            assert full["state"] == "done" and [p["state"] for p in full["points"]] == ["done"] * 5
            assert sum(len(p["runs"]) for p in full["points"]) == 10
    assert counts(db) == {"sweeps": 2, "points": 10, "runs": 20, "metrics": 0, "events": 4}


# ---------------------------------------------------------------- read-only and full disk


def _make_read_only(path: Path) -> None:
    """Read-only for whoever runs the tests: file mode for a user, the immutable flag for root."""
    path.chmod(0o444)
    if os.geteuid() == 0:
        res = subprocess.run(["chattr", "+i", str(path)], capture_output=True, text=True)
        if res.returncode != 0 or os.access(path, os.W_OK):
            pytest.skip(f"running as root and cannot make a file immutable here: {res.stderr.strip()}")


def _make_writable(path: Path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)
    path.chmod(0o644)


def test_read_only_database_file_gives_store_error(db):
    with Store(db) as s:
        sid = new_sweep(s)
    _make_read_only(db)
    try:
        before = db.read_bytes()
        with pytest.raises(StoreError) as exc:
            Store(db)
        msg = str(exc.value)
        assert str(db) in msg and "read-only" in msg and exc.value.operation == "open for writing"
        assert db.read_bytes() == before
    finally:
        _make_writable(db)
    with Store(db) as s:
        assert [x["id"] for x in s.list_sweeps()] == [sid]
