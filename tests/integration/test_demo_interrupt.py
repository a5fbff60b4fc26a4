"""Ctrl-C (SIGINT to the terminal's process group) or SIGTERM of ``rig demo`` during a sweep
(issue 24): the sweep ends ``interrupted`` with its reason, its unfinished point ``incomplete``,
and the stop is quiet: no traceback from a spawned process, no ERROR line about a closed store
or a sweep that could not be recorded, no leaked-semaphore warning. Before, the sweep stayed
``running`` in the store until the next start.

A real ``rig demo`` (emulated rig at real time, the paper sweep) in a process group of its own,
as a terminal runs ``make demo``; the store is read read-only beside it.
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _query(db, sql):
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
            return con.execute(sql).fetchall()
    except sqlite3.Error:
        return []


@pytest.mark.parametrize("how", ["SIGINT to the group (Ctrl-C)", "SIGTERM to rig demo"])
def test_a_stopped_demo_ends_its_sweep_interrupted_and_quietly(tmp_path, how):
    data = tmp_path / "demo"
    db = data / "demo.db"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "demo", "--data", str(data), "--port", str(_free_port()),
         "--estop-port", str(_free_port())],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # type: ignore[arg-type]
    reader.start()
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            done = _query(db, "SELECT COUNT(*) FROM points WHERE state = 'done'")
            running = _query(db, "SELECT COUNT(*) FROM points WHERE state = 'running'")
            if done and done[0][0] >= 1 and running and running[0][0] == 1:
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"no point ran within 240 s: {''.join(lines)[-3000:]}")
        before = len(lines)  # a busy machine may log a slow heartbeat during the sweep: not the stop's
        if how.startswith("SIGINT"):
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        proc.wait(90)
        reader.join(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)
    out = "".join(lines)
    after = "".join(lines[before:])
    assert proc.returncode in (0, 130), out[-3000:]
    assert "Traceback" not in out, out[-5000:]
    assert " ERROR " not in after, [line for line in after.splitlines() if " ERROR " in line]
    assert "leaked" not in out, out[-3000:]
    signame = "SIGINT" if how.startswith("SIGINT") else "SIGTERM"
    ((state, reason),) = _query(db, "SELECT state, state_reason FROM sweeps")
    assert state == "interrupted" and signame in reason, (state, reason)
    points = dict(_query(db, "SELECT state, COUNT(*) FROM points GROUP BY state"))
    assert points.get("done", 0) >= 1 and "running" not in points, points
    # the point being measured is left incomplete, its reason naming the stop; a point that failed
    # on its own before the stop (a busy machine's link timeout) keeps its own reason
    cut = _query(db, "SELECT state, state_reason FROM points WHERE state_reason LIKE '%stopped (SIG%'")
    assert all(st == "incomplete" and signame in why for st, why in cut), cut
    failed = _query(db, "SELECT state_reason FROM points WHERE state = 'failed'")
    assert len(cut) == 1 or failed, (cut, failed)
