"""``rig serve --workers 2`` against the emulated rig (issue 14: several uvicorn workers).

One rig process, two API worker processes under uvicorn's process manager, one token record.
Every wait is for a condition with a generous bound; nothing here times the machine."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest

from rig.sim.testing import wait_until
from tests.serve_rig import stop_served
from tests.presence import PresenceKeeper
from tests.stack import TOKEN, free_port

NEW_TOKEN = "rotated-token-abcdefgh"
SWEEP = {"frequencies_hz": [40, 20, 50], "commands_pct": [40], "periods": 16, "label": "workers"}


def _get(url: str, **kw):
    try:
        return httpx.get(url, timeout=2, **kw)
    except httpx.HTTPError:
        return None


def _children(pid: int) -> list[int]:
    out = []
    for st in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(st.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(st.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return out


def workers_answering(url: str, want: set[int] | None = None, tries: int = 400) -> set[int]:
    """The API worker pids seen answering health on fresh connections (until ``want`` are all seen)."""
    seen: set[int] = set()
    for _ in range(tries):
        r = _get(f"{url}/api/health")  # a new connection each time: the kernel hands it to any worker
        if r is not None and r.status_code == 200:
            seen.add(r.json()["api_process"]["pid"])
        if want is not None and want <= seen:
            break
        if want is None and len(seen) >= 2:
            break
    return seen


def per_worker(url: str, workers: set[int], call) -> dict[int, int]:
    """``call(client)``'s status as given by each worker (fresh connections until each has answered)."""
    got: dict[int, int] = {}
    for _ in range(400):
        with httpx.Client(base_url=url, timeout=5) as c:
            pid = c.get("/api/health").json()["api_process"]["pid"]  # same connection: same worker
            got.setdefault(pid, call(c))
        if workers <= set(got):
            break
    assert workers <= set(got), f"not every worker answered: {got}"
    return got


class SseReader:
    """Follows /api/events, reconnecting with Last-Event-ID whenever its connection ends
    (its worker killed, say); keeps every (id, kind) received."""

    def __init__(self, url: str):
        self.url, self.events, self.connects = url, [], 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        last = 0
        while not self._stop.is_set():
            try:
                with httpx.stream("GET", f"{self.url}/api/events", headers={"Last-Event-ID": str(last)},
                                  timeout=httpx.Timeout(5, read=30)) as r:
                    self.connects += 1
                    eid, kind = None, None
                    for line in r.iter_lines():
                        if self._stop.is_set():
                            return
                        if line.startswith("id: "):
                            eid = int(line[4:])
                        elif line.startswith("event: "):
                            kind = line[7:]
                        elif line == "" and kind is not None:
                            if eid is not None:
                                self.events.append((eid, kind))
                                last = eid
                            eid, kind = None, None
            except httpx.HTTPError:
                pass
            self._stop.wait(0.2)

    def kinds(self):
        return [k for _, k in self.events]

    def close(self):
        self._stop.set()


@pytest.fixture
def two_workers(tmp_path):
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=1.0).start()
    port, estop_port, db = free_port(), free_port(), tmp_path / "rig.db"
    cfg = tmp_path / "rig.toml"
    base = (Path(__file__).resolve().parents[2] / "config" / "rig.toml").read_text()
    assert "estop_port = 8001" in base  # the listener gets a free port of its own here
    cfg.write_text(base.replace("estop_port = 8001", f"estop_port = {estop_port}"))
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--config", str(cfg), "--workers", "2", "--port", str(port),
           "--db", str(db), "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"]
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen(cmd, env={**os.environ, "RIG_API_TOKEN": TOKEN}, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until(lambda: proc.poll() is not None or _get(f"{url}/api/health") is not None, 90, 0.2, "rig serve up")
        assert proc.poll() is None, (tmp_path / "serve.log").read_text()
        yield proc, url, estop_port, emu, db
    finally:
        stop_served(proc, log, emu)


def test_two_workers_share_the_token_serve_a_sweep_and_survive_a_sigkill(two_workers):
    proc, url, estop_port, emu, db = two_workers
    old, new = {"Authorization": f"Bearer {TOKEN}"}, {"Authorization": f"Bearer {NEW_TOKEN}"}

    # two API workers and the rig process, all children of rig serve
    workers = workers_answering(url)
    assert len(workers) == 2, workers
    rig_pid = httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]["pid"]
    assert workers | {rig_pid} <= set(_children(proc.pid))
    h = httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]
    assert h["up"] and h["pid"] == rig_pid and h["restarts"] == 0  # the supervisor's word, in a worker

    # a rotation through one worker: every worker and the e-stop listener refuse the old token
    with httpx.Client(base_url=url, timeout=5) as c:
        rotated_by = c.get("/api/health").json()["api_process"]["pid"]
        r = c.post("/api/token/rotate", json={"token": NEW_TOKEN}, headers=old)
        assert r.status_code == 200 and r.json()["token"] == NEW_TOKEN
    pause_unknown = "/api/sweeps/999999/pause"  # passes the token check, then 409 (no such sweep runs): nothing changes
    assert per_worker(url, workers, lambda c: c.post(pause_unknown, headers=old).status_code) == {w: 401 for w in workers}
    assert per_worker(url, workers, lambda c: c.post(pause_unknown, headers=new).status_code) == {w: 409 for w in workers}
    assert rotated_by in workers
    estop_url = f"http://127.0.0.1:{estop_port}/estop"
    r = httpx.post(estop_url, headers=old, timeout=5)
    assert r.status_code == 401 and "wrong (or was rotated)" in r.text
    assert httpx.post(estop_url, headers=new, timeout=5).status_code == 200
    assert httpx.post(f"{url}/api/reset", headers=new, timeout=10).status_code == 200

    # a sweep, followed over SSE; one worker SIGKILLed while it runs
    sse = SseReader(url)
    keeper = PresenceKeeper.for_service(url, NEW_TOKEN)  # an attended sweep: the operator is here throughout
    try:
        wait_until(lambda: sse.connects >= 1, 30, 0.05, "SSE connected")
        r = httpx.post(f"{url}/api/sweeps", json=SWEEP, headers=new, timeout=30)
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        wait_until(lambda: "point_started" in sse.kinds(), 60, 0.05, "the first point_started over SSE")
        victim = min(workers)
        os.kill(victim, signal.SIGKILL)
        survivor = (workers - {victim}).pop()
        # uvicorn's manager starts a worker in its place; the other one serves meanwhile
        replacement = wait_until(lambda: workers_answering(url, tries=20) - workers, 60, 0.1, "a new worker")
        assert workers_answering(url, want={survivor} | replacement) >= {survivor} | replacement
        # the sweep goes on in the rig process, untouched
        def ended():
            s = _get(f"{url}/api/sweeps/{sid}")
            return s is not None and s.status_code == 200 and s.json()["state"] in ("done", "failed", "aborted")
        wait_until(ended, 120, 0.2, "the sweep ended")
        wait_until(lambda: sse.kinds().count("point_done") >= 3, 30, 0.05, "all point_done over SSE")
    finally:
        keeper.stop()
        sse.close()
    # reads from every worker now alive agree, and nothing was lost
    alive = workers_answering(url, want={survivor} | replacement)
    views = per_worker(url, alive, lambda c: c.get(f"/api/sweeps/{sid}").status_code)
    assert set(views.values()) == {200}
    sweep = httpx.get(f"{url}/api/sweeps/{sid}", timeout=5).json()
    assert sweep["state"] == "done" and [p["state"] for p in sweep["points"]] == ["done"] * 3
    assert httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]["pid"] == rig_pid  # never restarted
    # every event of the sweep reached the SSE client exactly once, in order, across its reconnect
    got = [eid for eid, _ in sse.events]
    assert got == sorted(set(got))
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        stored = [row[0] for row in con.execute("SELECT id FROM stream WHERE sweep_id = ? ORDER BY id", (sid,))]
    assert stored and set(stored) <= set(got), sorted(set(stored) - set(got))

    # SIGTERM with an SSE stream open: the workers stop, the rig process zeroes the outputs, exit 0
    with httpx.stream("GET", f"{url}/api/events", timeout=httpx.Timeout(5, read=60)) as r:
        next(r.iter_lines())
        proc.terminate()
        assert proc.wait(60) == 0
    assert emu.outputs == (0, 0)
    gone = lambda pid: not Path(f"/proc/{pid}").exists() or _state(pid) == "Z"  # noqa: E731
    wait_until(lambda: all(gone(p) for p in workers | replacement | {rig_pid}), 10, 0.05, "no process left")


def _state(pid: int) -> str:
    try:
        line = next(x for x in Path(f"/proc/{pid}/status").read_text().splitlines() if x.startswith("State:"))
        return line.split()[1]
    except (OSError, StopIteration):
        return "Z"


def test_a_restarted_rig_process_and_then_a_killed_rig_serve(two_workers):
    """The rig process SIGKILLed: every worker's health shows the restart, and the new rig
    process's e-stop listener takes the (shared) token. Then ``rig serve`` SIGKILLed: uvicorn's
    workers alone would serve on with the rig process gone; ours follow their parent."""
    proc, url, estop_port, emu, _ = two_workers
    workers = workers_answering(url)
    assert len(workers) == 2, workers
    first_rig = httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]["pid"]
    os.kill(first_rig, signal.SIGKILL)

    def restarted(c):
        rp = c.get("/api/health").json()["rig_process"]
        return (rp["restarts"], rp["last_exit"], rp["pid"] not in (None, first_rig))

    wait_until(lambda: set(per_worker(url, workers, restarted).values()) == {(1, -signal.SIGKILL, True)},
               60, 0.2, "every worker sees the restarted rig process")
    rig_pid = httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]["pid"]
    r = httpx.post(f"http://127.0.0.1:{estop_port}/estop", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5)
    assert r.status_code == 200, r.text
    proc.kill()
    proc.wait(10)
    gone = lambda pid: not Path(f"/proc/{pid}").exists() or _state(pid) == "Z"  # noqa: E731
    wait_until(lambda: all(gone(p) for p in workers | {rig_pid}), 15, 0.05, "workers and rig process exit")
    assert _get(f"{url}/api/health") is None  # nobody answers on the port any more
    assert emu.outputs == (0, 0)
