"""Fault injection against the emulator and real SQLite (issue 8): what each fault does to the
outputs and to the data. docs/reliability.md summarises these; the SIGKILL of ``rig serve``
is in tests/integration/test_service.py (test_kill_and_restart_shows_interrupted_with_no_point_lost) and,
with the watchdog and the point that was running, here."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from rig.plc.interface import Fault, State, StatusFlags
from rig.settings import SweepSettings
from rig.store import Store
from rig.sim.testing import wait_until as poll_until
from tests.presence import PresenceKeeper
from tests.stack import TOKEN, free_port, rig_stack

pytestmark = pytest.mark.timeout(240)

# 50 Hz first (quick), then a 5 Hz point whose single run plays 1.6 s: long enough to hit mid-run.
SWEEP = {"frequencies_hz": [50, 5, 40], "commands_pct": [60], "periods": 8, "label": "fault"}


def wait_until(pred, timeout, what):
    return poll_until(pred, timeout, interval=0.005, what=what)


def _assert_interrupted_keeping_point_0(url, sid, before, db):
    """After a kill mid-point 1: the sweep is interrupted, point 1 incomplete, point 0 as it was, the store sound."""
    s = httpx.get(f"{url}/api/sweeps/{sid}", timeout=5).json()
    assert s["state"] == "interrupted" and s["reason"], s
    p1 = next(p for p in s["points"] if p["index"] == 1)
    assert p1["state"] == "incomplete" and p1["reason"]
    assert s["points"][0]["measured"] == before[0]["measured"] and s["points"][0]["simulated"] == before[0]["simulated"]
    store = Store(db)
    try:
        assert store.integrity_problems(samples=True) == []
    finally:
        store.close()


def start_and_reach_point1_running(st):
    """Start SWEEP; return (sweep id, point 0 as stored) once point 1's single run plays."""
    r = st.post("/api/sweeps", SWEEP)
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    st.wait_points_done(sid, 1, timeout=60)
    wait_until(lambda: st.emulator.status().state == State.RUNNING and st.emulator.outputs != (0, 0)
               and st.emulator.status().run_samples == 1600, 30, "point 1 running")
    return sid, next(p for p in st.sweep(sid)["points"] if p["index"] == 0)


def assert_point0_kept(st, sid, p0_before):
    p0 = next(p for p in st.sweep(sid)["points"] if p["index"] == 0)
    assert p0["state"] == "done"
    assert p0["measured"] == p0_before["measured"] and p0["simulated"] == p0_before["simulated"]
    store = Store(st.settings.service.database)
    try:
        assert store.integrity_problems(samples=True) == []
        runs = store.sweep_runs(sid)
        assert {(r.frequency_hz, r.valves) for r in runs} >= {(50.0, "single"), (50.0, "dual")}
    finally:
        store.close()


# ---------------------------------------------------------------- the PLC goes away


@pytest.mark.parametrize("policy,restart,end_state", [
    # the rig comes back, but OB100 latched "CPU restart": only a person's reset clears it (issue 24)
    ("continue", True, "failed"),
    ("continue", False, "failed"),   # it does not: the sweep stops once recover_timeout_s is up
    ("stop", True, "failed"),        # policy stop: the sweep ends at the failed point
])
def test_emulator_killed_mid_run(tmp_path, policy, restart, end_state):
    settings = SweepSettings(export_timeout_s=10, on_point_failure=policy, recover_timeout_s=15 if restart else 2)
    with rig_stack(tmp_path, time_scale=1.0, sweep_settings=settings) as st:
        sid, p0 = start_and_reach_point1_running(st)
        emu = st.emulator
        emu.kill()  # power loss: the connections drop, the program stops
        assert emu.outputs == (0, 0)
        if restart:
            time.sleep(0.5)
            c_kill = emu.cycle_count
            emu.restart()  # power back: OB100 faults the run it found RUNNING (a person resets it)
            wait_until(lambda: emu.cycle_count > c_kill, 5, "the program runs again after the restart")
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=90)
        assert s["state"] == end_state, s["reason"]
        p1 = next(p for p in s["points"] if p["index"] == 1)
        assert p1["state"] == "failed"
        assert "PlcConnectionError" in p1["reason"] and "link to the PLC" in p1["reason"], p1["reason"]
        assert_point0_kept(st, sid, p0)
        p2 = next(p for p in s["points"] if p["index"] == 2)
        if end_state == "done":
            assert s["reason"] == "1 point(s) failed"
            assert p2["state"] == "done" and p2["measured"] and p2["simulated"]
            assert st.sweep(sid)["progress"]["done"] == 2
        else:
            assert p2["state"] == "pending"
            if policy == "stop":
                assert s["reason"].startswith("point 1 (5 Hz, 60 %) failed: PlcConnectionError")
            elif restart:  # the recovery does not clear the CPU-restart fault; a person does
                assert "did not recover" in s["reason"] and "fault cpu_restart" in s["reason"], s["reason"]
                assert "person's reset" in s["reason"] and emu.status().fault == Fault.CPU_RESTART
            else:
                assert "did not recover" in s["reason"] and "not reachable within 2.0 s" in s["reason"], s["reason"]
        if restart:
            assert emu.outputs == (0, 0) and emu.status().state in (State.IDLE, State.DONE, State.FAULT)


def test_link_cut_mid_run_trips_the_watchdog_and_the_sweep_waits_for_a_person(tmp_path):
    """The PLC keeps running but the host is cut off: nothing but the watchdog can zero the outputs.
    Once the link is back the watchdog fault stays until a person's reset (issue 24)."""
    settings = SweepSettings(export_timeout_s=10, recover_timeout_s=20)
    with rig_stack(tmp_path, time_scale=1.0, sweep_settings=settings, link_proxy=True) as st:
        sid, p0 = start_and_reach_point1_running(st)
        emu = st.emulator
        c0 = emu.cycle_count
        t_cut = time.monotonic()
        st.proxy.cut()
        wait_until(lambda: emu.status().state == State.FAULT, 2.0, "watchdog trip")
        t_trip = time.monotonic() - t_cut
        status = emu.status()
        assert status.fault == Fault.WATCHDOG and status.flags & StatusFlags.WATCHDOG_TRIPPED
        assert emu.outputs == (0, 0)
        # the outputs were live until the watchdog: at most 500 ms of heartbeat silence (+ the last 100 ms beat)
        cyc, u1, _ = emu.output_trace(c0)
        last_live = int(cyc[u1 != 0].max())
        print(f"\nlink cut: outputs live {(last_live - c0) * 1e-3:.3f} s after the cut, watchdog state seen after {t_trip:.3f} s")
        assert 0.3 <= (last_live - c0) * 1e-3 <= 0.75, (last_live - c0)
        assert t_trip < 2.0  # the host saw it within its bound (the PLC-side timing is the cycle check above)
        time.sleep(0.5)
        st.proxy.restore()
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=90)
        assert s["state"] == "failed" and "fault watchdog" in s["reason"] and "person's reset" in s["reason"], s["reason"]
        p1 = next(p for p in s["points"] if p["index"] == 1)
        assert p1["state"] == "failed" and "PlcConnectionError" in p1["reason"]
        assert next(p for p in s["points"] if p["index"] == 2)["state"] == "pending"
        assert emu.outputs == (0, 0) and emu.status().fault == Fault.WATCHDOG
        assert_point0_kept(st, sid, p0)


def test_plc_to_stop_mid_run(tmp_path):
    settings = SweepSettings(export_timeout_s=10, recover_timeout_s=20)
    with rig_stack(tmp_path, time_scale=1.0, sweep_settings=settings) as st:
        sid, p0 = start_and_reach_point1_running(st)
        emu = st.emulator
        emu.set_cpu_mode("STOP")  # the mode switch, or a PG's STOP
        wait_until(lambda: emu.outputs == (0, 0), 0.1, "outputs disabled in STOP")
        wait_until(lambda: "PlcStopMode" in (next(p for p in st.sweep(sid)["points"] if p["index"] == 1)["reason"] or ""),
                   10, "point 1 failed with the STOP")
        time.sleep(1.0)  # the runner waits for RUN (recover_timeout_s); the operator switches back
        emu.set_cpu_mode("RUN")
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=90)
        # OB100 latched "CPU restart" (the CPU went through STOP mid-run): the recovery leaves it to a person
        assert s["state"] == "failed" and "fault cpu_restart" in s["reason"] and "person's reset" in s["reason"], s["reason"]
        p1 = next(p for p in s["points"] if p["index"] == 1)
        assert p1["state"] == "failed" and "STOP mode" in p1["reason"], p1["reason"]
        assert next(p for p in s["points"] if p["index"] == 2)["state"] == "pending"
        assert_point0_kept(st, sid, p0)
        assert emu.outputs == (0, 0)


# ---------------------------------------------------------------- the export file


class ExportRelay:
    """Stands between the emulated VIBXPERT and the export folder: passes files on, or mangles one."""

    def __init__(self, emulator, inbox: Path, staging: Path):
        self.emulator, self.inbox, self.staging = emulator, inbox, staging
        staging.mkdir(parents=True, exist_ok=True)
        emulator.export_dir = staging
        self.rule = None  # (frequency_hz, valves, action)
        self.mangled: dict[str, bytes] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            for p in sorted(self.staging.glob("run_*.txt")):
                data = p.read_bytes()
                p.unlink()
                m = re.search(rb"Comment;f=([\d.]+) Hz c=[\d.]+ % valves=(\w+)", data)
                key = (float(m.group(1)), m.group(2).decode()) if m else None
                if self.rule is not None and key == self.rule[:2]:
                    action = self.rule[2]
                    if action == "drop":
                        self.mangled[p.name] = b""
                        continue
                    if action == "truncate":
                        data = data[: int(len(data) * 0.6)]
                    elif action == "garbage":
                        i = data.index(b"[Data]") + 200
                        data = data[:i] + b"\x00\xffnot a number;;;\n" + data[i:]
                    self.mangled[p.name] = data
                tmp = self.inbox / f".{p.name}.part"
                tmp.write_bytes(data)
                os.replace(tmp, self.inbox / p.name)
            time.sleep(0.01)

    def close(self):
        self._stop.set()
        self._thread.join(5)


@pytest.fixture(scope="module")
def relay_stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("relay")
    with rig_stack(tmp, time_scale=0.0, sweep_settings=SweepSettings(export_timeout_s=2.0, recover_timeout_s=10)) as st:
        relay = ExportRelay(st.emulator, st.exports, tmp / "staging")
        st.relay = relay
        yield st
        relay.close()


@pytest.mark.parametrize("action", ["truncate", "garbage"])
def test_corrupt_export_is_quarantined_and_the_point_marked(relay_stack, action):
    st = relay_stack
    st.relay.rule = (5.0, "dual", action)
    sid = st.post("/api/sweeps", {**SWEEP, "label": action}).json()["id"]
    s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=90)
    st.relay.rule = None
    assert s["state"] == "done" and s["reason"] == "1 point(s) failed", s["reason"]
    p1 = next(p for p in s["points"] if p["index"] == 1)
    assert p1["state"] == "failed"
    assert p1["reason"].startswith("ExportRejected: the export of run") and "does not parse and was moved to" in p1["reason"]
    # the single run of that point was stored before; the bad dual run was not
    assert p1["runs"] == ["single"]
    name = re.search(r"\((run_\d+\.txt)\)", p1["reason"]).group(1)
    q = st.exports / "quarantine" / name
    assert q.read_bytes() == st.relay.mangled[name]  # kept byte for byte
    assert (st.exports / "quarantine" / f"{name}.error.txt").read_text().startswith(str(st.exports / name))
    assert not (st.exports / name).exists()
    assert [p["state"] for p in s["points"]] == ["done", "failed", "done"]
    assert st.emulator.outputs == (0, 0)
    store = Store(st.settings.service.database)
    try:
        assert store.integrity_problems(samples=True) == []
    finally:
        store.close()


def test_export_that_never_arrives_times_out_with_a_reason(relay_stack):
    st = relay_stack
    st.relay.rule = (5.0, "single", "drop")
    sid = st.post("/api/sweeps", {**SWEEP, "label": "drop"}).json()["id"]
    s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=90)
    st.relay.rule = None
    assert s["state"] == "done" and s["reason"] == "1 point(s) failed", s["reason"]
    p1 = next(p for p in s["points"] if p["index"] == 1)
    assert p1["state"] == "failed" and p1["runs"] == []
    assert re.fullmatch(r"ExportTimeout: no export file with Measurement ID \d+ arrived in .* within 2 s", p1["reason"]), p1["reason"]
    assert [p["state"] for p in s["points"]] == ["done", "failed", "done"]


# ---------------------------------------------------------------- the store


def _runs_per_point(db, sid):
    store = Store(db)
    try:
        assert store.integrity_problems(samples=True) == []
        return {p["index"]: [r["valves"] for r in p["runs"]] for p in store.get_sweep(sid)["points"]}
    finally:
        store.close()


def test_full_disk_stops_the_sweep_with_a_clear_error_and_no_half_rows(tmp_path):
    with rig_stack(tmp_path, time_scale=0.0) as st:
        store = st.rig.store
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40, 30, 20], "commands_pct": [60], "periods": 8}).json()["id"]
        st.wait_points_done(sid, 1)
        with store._lock:  # a few pages left: state changes fit, a run's samples (~80 kB) do not
            n = store._conn.execute("PRAGMA page_count").fetchone()[0]
            store._conn.execute(f"PRAGMA max_page_count = {n + 6}")
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=60)
        assert s["state"] == "failed"
        assert "the store failed, so the sweep stopped" in s["reason"] and "disk is full" in s["reason"], s["reason"]
        failed = [p for p in s["points"] if p["state"] == "failed"]
        assert len(failed) == 1 and "disk is full" in failed[0]["reason"] and "nothing of this operation was stored" in failed[0]["reason"]
        assert all(p["state"] == "pending" for p in s["points"] if p["index"] > failed[0]["index"])
        assert st.emulator.outputs == (0, 0)
        # API: starting a sweep now is a clear 507, and nothing of it is stored
        n_sweeps = len(store.list_sweeps())
        r = st.post("/api/sweeps", {"frequencies_hz": list(range(5, 105, 5)), "commands_pct": [20, 40, 60, 80, 100],
                                    "label": "x" * 200})
        if r.status_code != 202:  # a small sweep may still fit; a 100-point one does not
            assert r.status_code == 507 and "disk is full" in r.json()["detail"], r.text
            assert len(store.list_sweeps()) == n_sweeps
        else:
            st.post(f"/api/sweeps/{r.json()['id']}/abort")
            st.wait_state(r.json()["id"], {"aborted", "failed"})
        # every run row is whole: the done points have both runs, the failed add_run left nothing
        runs = _runs_per_point(st.settings.service.database, sid)
        for p in s["points"]:
            if p["state"] == "done":
                assert runs[p["index"]] == ["single", "dual"]
        assert runs[failed[0]["index"]] in ([], ["single"])
        with store._lock:
            store._conn.execute("PRAGMA max_page_count = 1073741823")
        r = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6})
        assert r.status_code == 202 and st.wait_state(r.json()["id"], {"done", "failed"})["state"] == "done"


def test_read_only_database_stops_the_sweep_with_a_clear_error(tmp_path):
    with rig_stack(tmp_path, time_scale=0.0) as st:
        store = st.rig.store
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40, 30, 20], "commands_pct": [60], "periods": 8}).json()["id"]
        st.wait_points_done(sid, 1)
        with store._lock:
            store._conn.execute("PRAGMA query_only = ON")  # SQLite answers SQLITE_READONLY to every write
        wait_until(lambda: st.rig.runner.active_id is None, 30, "the runner stops")
        s = st.sweep(sid)
        # the store could not record the end either: the API says so instead of "running"
        assert s["state"] == "failed", s
        assert "read-only" in s["reason"] and "not recorded in the store" in s["reason"], s["reason"]
        assert st.emulator.outputs == (0, 0)
        r = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6})
        assert r.status_code == 503 and "read-only" in r.json()["detail"] and "nothing of this operation was stored" in r.json()["detail"], r.text
        with store._lock:
            store._conn.execute("PRAGMA query_only = OFF")
        runs = _runs_per_point(st.settings.service.database, sid)
        assert all(v in ([], ["single"], ["single", "dual"]) for v in runs.values())
        assert runs[0] == ["single", "dual"]
        assert len(store.list_sweeps()) == 1  # the refused sweep left no row


# ---------------------------------------------------------------- SIGKILL of the service


def test_sigkill_of_the_service_mid_run(tmp_path):
    """The watchdog zeroes the outputs, the restart shows ``interrupted``, the running point is
    ``incomplete`` with its stored runs named, and the finished points are intact."""
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=1.0).start()
    port, db = free_port(), tmp_path / "rig.db"
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--port", str(port), "--estop-port", str(free_port()), "--db", str(db),
           "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"]
    env = {**os.environ, "RIG_API_TOKEN": TOKEN}
    url = f"http://127.0.0.1:{port}"

    def start():
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_until(lambda: _get(f"{url}/api/health") is not None, 60, "rig serve up")
        except AssertionError:
            proc.kill()
            raise
        return proc

    proc = start()
    keeper = PresenceKeeper.for_service(url, TOKEN)  # attended sweeps: the operator is here throughout
    try:
        # 20 periods: point 1 (5 Hz) plays 4 s, so on a busy machine it is still playing when the
        # service dies after the look-ups below (with 1.6 s it could end first: no watchdog trip).
        sweep = {**SWEEP, "periods": 20}
        sid = httpx.post(f"{url}/api/sweeps", json=sweep, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10).json()["id"]
        wait_until(lambda: emu.status().state == State.RUNNING and emu.status().run_samples == 4000, 60, "point 1 running")
        before = {p["index"]: p for p in httpx.get(f"{url}/api/sweeps/{sid}", timeout=5).json()["points"] if p["state"] == "done"}
        assert list(before) == [0]
        children = _children(proc.pid)
        assert children, "the live simulator's worker process"
        c0 = emu.cycle_count  # right before the kill: the watchdog is timed from here
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        wait_until(lambda: emu.status().state == State.FAULT, 2.0, "watchdog trip")
        st_ = emu.status()
        assert st_.fault == Fault.WATCHDOG and st_.flags & StatusFlags.WATCHDOG_TRIPPED and emu.outputs == (0, 0)
        # the outputs were live for less than 1 s after the kill (measured in PLC cycles, from the
        # output trace, not from when this busy test process got round to looking)
        cyc, u1, _ = emu.output_trace(c0)
        live = cyc[u1 != 0]
        assert live.size > 0, "the run was playing when the service was killed"
        assert (int(live.max()) - c0) * 1e-3 < 1.0, int(live.max()) - c0
        # the simulator worker does not outlive the killed service
        wait_until(lambda: not any(Path(f"/proc/{c}").exists() for c in children), 5, "orphaned simulator worker exits")
        proc = start()
        _assert_interrupted_keeping_point_0(url, sid, before, db)
        h = httpx.get(f"{url}/api/health", timeout=5).json()
        assert h["interrupted_on_startup"] == [sid] and h["plc"]["outputs"] == [0, 0]
        assert h["plc"]["state"] == "fault" and h["plc"]["watchdog_tripped"]
        assert emu.outputs == (0, 0)
    finally:
        keeper.stop()
        proc.kill()
        proc.wait(10)
        emu.stop()


@pytest.mark.serial  # wall-clock bounds (e-stop, watchdog): decided alone, not under the suite's own load
def test_sigkill_of_the_rig_process_mid_run(tmp_path):
    """The rig process (PLC client, heartbeat, runner) dies under `rig serve`: the watchdog zeroes
    the outputs, the API process stays up and restarts it, the sweep is ``interrupted`` with the
    running point ``incomplete``, and the finished point is intact. A new sweep then runs."""
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=1.0).start()
    port, db = free_port(), tmp_path / "rig.db"
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--port", str(port), "--estop-port", str(free_port()), "--db", str(db),
           "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"]
    env = {**os.environ, "RIG_API_TOKEN": TOKEN}
    auth = {"Authorization": f"Bearer {TOKEN}"}
    url = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: _get(f"{url}/api/health") is not None, 60, "rig serve up")
        rig_pid = httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]["pid"]
        assert rig_pid in _children(proc.pid)  # the rig process is the API process's child
        keeper = PresenceKeeper.for_service(url, TOKEN)  # attended sweeps: the operator is here throughout
        # 40 periods: point 1 (5 Hz) plays 8 s, so on a busy machine it still plays when the kill comes
        sid = httpx.post(f"{url}/api/sweeps", json={**SWEEP, "periods": 40}, headers=auth, timeout=10).json()["id"]
        wait_until(lambda: emu.status().state == State.RUNNING and emu.status().run_samples == 8000, 60, "point 1 running")
        before = {p["index"]: p for p in httpx.get(f"{url}/api/sweeps/{sid}", timeout=5).json()["points"] if p["state"] == "done"}
        assert list(before) == [0]
        c0 = emu.cycle_count
        assert emu.status().state == State.RUNNING  # still playing: only the watchdog can zero it now
        os.kill(rig_pid, signal.SIGKILL)
        wait_until(lambda: emu.status().state == State.FAULT, 5.0, "watchdog trip")
        st_ = emu.status()
        assert st_.fault == Fault.WATCHDOG and st_.flags & StatusFlags.WATCHDOG_TRIPPED and emu.outputs == (0, 0)
        cyc, u1, _ = emu.output_trace(c0)
        live = cyc[u1 != 0]
        assert live.size > 0, "the run was playing when the rig process was killed"
        assert (int(live.max()) - c0) * 1e-3 < 1.0, int(live.max()) - c0  # emulated cycles, not this test's clock
        assert proc.poll() is None  # the API process lives on
        # the API process restarts the rig process, which marks the sweep interrupted
        def restarted():
            r = _get(f"{url}/api/health")
            # the supervisor's pid is set before the new rig process answers its first status call
            return r is not None and r.json()["rig_process"]["pid"] not in (None, rig_pid) and r.json()["rig_process"]["answered"]

        wait_until(restarted, 60, "the rig process restarted and answers")
        h = httpx.get(f"{url}/api/health", timeout=5).json()
        assert h["rig_process"]["restarts"] == 1 and h["rig_process"]["last_exit"] == -signal.SIGKILL
        assert h["interrupted_on_startup"] == [sid]
        _assert_interrupted_keeping_point_0(url, sid, before, db)
        # the rig works again: reset the watchdog fault, run a point
        assert httpx.post(f"{url}/api/reset", headers=auth, timeout=10).status_code == 200
        sid2 = httpx.post(f"{url}/api/sweeps", json={"frequencies_hz": [50], "commands_pct": [20], "periods": 6},
                          headers=auth, timeout=10).json()["id"]
        wait_until(lambda: httpx.get(f"{url}/api/sweeps/{sid2}", timeout=5).json()["state"] in ("done", "failed"), 60,
                   "the next sweep ended")
        assert httpx.get(f"{url}/api/sweeps/{sid2}", timeout=5).json()["state"] == "done"
    finally:
        if "keeper" in locals():
            keeper.stop()
        proc.terminate()
        try:
            assert proc.wait(30) == 0  # a clean stop: the rig process zeroed the outputs and closed the store
        finally:
            proc.kill()
            emu.stop()


def _get(url):
    try:
        r = httpx.get(url, timeout=1)
        return r if r.status_code == 200 else None
    except httpx.HTTPError:
        return None


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


# ---------------------------------------------------------------- the simulator process


def test_simulator_process_dies_mid_sweep(tmp_path):
    """An unexpected error (the live simulator's worker is killed, e.g. by the OOM killer):
    outputs to 0 V, the point that was running is marked failed with the reason, the sweep
    is ``failed``, and the points before it are kept."""
    with rig_stack(tmp_path, time_scale=1.0) as st:
        sid, p0 = start_and_reach_point1_running(st)
        for proc in list(st.rig.simulator._pool._processes.values()):
            os.kill(proc.pid, signal.SIGKILL)
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=60)
        assert s["state"] == "failed" and s["reason"].startswith("unexpected error: BrokenProcessPool"), s["reason"]
        states = [p["state"] for p in s["points"]]
        k = states.index("failed")  # point 1, or point 2 if point 1's simulation had already finished
        assert k in (1, 2) and states == ["done"] * k + ["failed"] + ["pending"] * (2 - k), states
        assert "unexpected error: BrokenProcessPool" in s["points"][k]["reason"]
        assert st.emulator.outputs == (0, 0)
        assert_point0_kept(st, sid, p0)
