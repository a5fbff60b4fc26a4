"""An e-stop and every fault a person must look at stay latched until a person's reset (issue 24).

For every such fault kind, and for each way a sweep could move the valves again (a start, a
resume, a confirmation sweep, the runner's recovery after a failed point), nothing moves: both
valve outputs stay 0 and the PLC plays no table (its RunId does not advance) until
``POST /api/reset``. The calls answer 409 naming the fault. Against the emulator at real time,
through the whole stack (API, channel, rig core, PLC client). Before the fix a start was taken
(202), point 0 failed, the recovery reset the PLC itself and point 1 ran on both valves.
"""

from __future__ import annotations

import struct
import time

import pytest
import snap7

from rig.plc import interface as I
from rig.plc.interface import Fault, State
from rig.settings import SweepSettings
from rig.sim.testing import wait_until
from tests.stack import rig_stack

pytestmark = pytest.mark.timeout(600)

# A fault a person must look at, each caused the way the rig would meet it where the emulator can.
PERSON_FAULTS = [Fault.ESTOP, Fault.WATCHDOG, Fault.CPU_RESTART, Fault.HOMING_TIMEOUT, Fault.END_STOP,
                 Fault.INTERNAL, Fault.SENSOR, Fault.OVERRUN]
TWO_POINTS = {"frequencies_hz": [50, 40], "commands_pct": [60], "periods": 5, "label": "latch"}
THREE_POINTS = {**TWO_POINTS, "frequencies_hz": [50, 40, 30]}  # resume: point 1 fails, the old recovery, point 2 moves
# the recovery cases: point 0 plays 1 s per run, long enough for the watchdog's 500 ms
RECOVERY_POINTS = {**TWO_POINTS, "frequencies_hz": [5, 50]}
ONE_POINT = {"frequencies_hz": [50], "commands_pct": [20], "periods": 5, "label": "after the reset"}


@pytest.fixture(scope="module")
def st(tmp_path_factory):
    settings = SweepSettings(export_timeout_s=10.0, recover_timeout_s=5.0)
    with rig_stack(tmp_path_factory.mktemp("latch"), time_scale=1.0, sweep_settings=settings) as s:
        wait_until(lambda: s.rig.driver.client.heartbeat_running, 10, what="the heartbeat")
        yield s


@pytest.fixture(autouse=True)
def clean(st):
    """Each case starts and ends with no sweep running and the PLC reset by a person."""
    yield
    if st.rig.runner.active_id is not None:
        st.post(f"/api/sweeps/{st.rig.runner.active_id}/abort")
    wait_until(lambda: st.rig.runner.active_id is None, 30, what="no sweep running")
    st.emulator.end_stop_open = False
    st.emulator.position_override = None
    if st.emulator.cpu_mode != "RUN":
        st.emulator.set_cpu_mode("RUN")
    st.rig.driver.client.resume_heartbeat()
    r = st.post("/api/reset")
    assert r.status_code == 200, r.text


def hmi_estop(st) -> None:
    """An e-stop this host did not write: another client (an HMI, a VAT table) sets DB100.Estop."""
    other = snap7.Client()
    other.connect("127.0.0.1", I.RACK, I.SLOT, st.emulator.port)
    try:
        other.db_write(I.DB_CONTROL, I.CTL_ESTOP, bytearray(struct.pack(">h", 1)))
    finally:
        other.disconnect()
    wait_until(lambda: st.emulator.status().estop_active, 5, what="the PLC sees the e-stop")


def latch_now(st, fault: Fault, *, api_estop: bool = True) -> None:
    """Latch ``fault`` while nothing runs (as one left over from the last sweep would be)."""
    if fault == Fault.ESTOP:
        if api_estop:  # the case: the operator pressed E-STOP
            assert st.post("/api/estop", auth=False).status_code == 200
        else:
            hmi_estop(st)
    else:
        st.emulator.latch_fault(fault)
    wait_until(lambda: st.emulator.status().state == State.FAULT, 5, what=f"the PLC in fault {fault.name}")
    wait_until(lambda: st.rig.driver.status().get("state") == "fault", 5, what="the rig process sees it")


def cause_mid_run(st, fault: Fault) -> None:
    """Cause ``fault`` while a run plays, the way the rig meets it."""
    emu = st.emulator
    if fault == Fault.ESTOP:
        hmi_estop(st)
    elif fault == Fault.WATCHDOG:
        st.rig.driver.client.stop_heartbeat()  # the host's beat stops: the PLC trips after 500 ms
    elif fault == Fault.CPU_RESTART:
        emu.set_cpu_mode("STOP")  # the mode switch; back to RUN below: OB100 faults the run it found
    elif fault == Fault.END_STOP:
        emu.end_stop_open = True
    elif fault == Fault.SENSOR:
        emu.position_override = I.AI_OVERFLOW
    elif fault == Fault.OVERRUN:
        emu.inject_overrun()
    else:  # homing timeout (30 s of homing), the emulator's internal failure
        emu.latch_fault(fault)
    if fault == Fault.CPU_RESTART:
        time.sleep(0.3)
        emu.set_cpu_mode("RUN")
    wait_until(lambda: emu.status().state == State.FAULT, 10, what=f"the PLC in fault {fault.name}")
    assert emu.status().fault == fault, emu.status().fault
    if fault == Fault.WATCHDOG:
        st.rig.driver.client.resume_heartbeat()  # the host is fine again; the fault stays latched
    emu.end_stop_open = False
    emu.position_override = None


def moved_since(st, cycle: int, run_id: int) -> str | None:
    """What moved since ``cycle``: a non-zero output, or a table played (RunId advanced)."""
    emu = st.emulator
    _, u1, u2 = emu.output_trace(cycle)
    if (u1 != 0).any() or (u2 != 0).any():
        return f"outputs moved: valve 1 up to {int(abs(u1).max())}, valve 2 up to {int(abs(u2).max())} counts"
    if emu.status().run_id != run_id:
        return f"the PLC started run(s) {run_id + 1}..{emu.status().run_id}"
    return None


def settle(st, timeout=60.0) -> None:
    """Let whatever was started play out (on the old code: the recovery and point 1), then look."""
    deadline = time.monotonic() + timeout
    while st.rig.runner.active_id is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)


def mark(st) -> tuple[int, int]:
    return st.emulator.cycle_count, st.emulator.status().run_id


@pytest.mark.parametrize("fault", PERSON_FAULTS, ids=lambda f: f.name.lower())
def test_a_start_does_not_clear_the_fault(st, fault):
    latch_now(st, fault)
    c0, r0 = mark(st)
    r = st.post("/api/sweeps", TWO_POINTS)
    settle(st)
    assert moved_since(st, c0, r0) is None, moved_since(st, c0, r0)
    assert st.emulator.status().state == State.FAULT and st.emulator.status().fault == fault
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert "person's reset" in detail and (fault == Fault.ESTOP and "e-stopped" in detail
                                           or f"fault {fault.name.lower()}" in detail), detail
    assert st.http.get("/api/health").json()["plc"]["person_reset_required"] is True
    # a person's reset, and the same start runs
    assert st.post("/api/reset").status_code == 200
    r = st.post("/api/sweeps", ONE_POINT)
    assert r.status_code == 202, r.text
    assert st.wait_state(r.json()["id"], {"done", "failed", "aborted"}, 60)["state"] == "done"


@pytest.mark.parametrize("fault", PERSON_FAULTS, ids=lambda f: f.name.lower())
def test_a_confirmation_sweep_does_not_clear_the_fault(st, fault):
    r = st.post("/api/models", {"parameters": {"zeta": 0.3}, "label": f"to confirm ({fault.name})"})
    assert r.status_code in (200, 201), r.text
    vid = r.json()["id"]
    latch_now(st, fault)
    c0, r0 = mark(st)
    r = st.post("/api/sweeps", {**TWO_POINTS, "confirms": vid})
    settle(st)
    assert moved_since(st, c0, r0) is None, moved_since(st, c0, r0)
    assert r.status_code == 409, r.text
    assert "person's reset" in r.json()["detail"], r.text


@pytest.mark.parametrize("fault", PERSON_FAULTS, ids=lambda f: f.name.lower())
def test_a_resume_does_not_clear_the_fault(st, fault):
    sid = st.post("/api/sweeps", THREE_POINTS).json()["id"]
    assert st.post(f"/api/sweeps/{sid}/pause").status_code in (200, 202)
    st.wait_state(sid, {"paused"}, 60)  # after point 0, outputs at 0
    latch_now(st, fault, api_estop=False)  # the API's e-stop would abort the paused sweep
    c0, r0 = mark(st)
    r = st.post(f"/api/sweeps/{sid}/resume")
    # the old code resumed at once: point 1 failed, the recovery reset, point 2 ran
    deadline = time.monotonic() + 6.0
    while time.monotonic() < deadline and st.sweep(sid)["state"] not in ("done", "failed", "aborted"):
        time.sleep(0.1)
    assert moved_since(st, c0, r0) is None, moved_since(st, c0, r0)
    assert r.status_code == 409, r.text
    assert "person's reset" in r.json()["detail"], r.text
    assert st.sweep(sid)["state"] == "paused"
    # a person's reset, then the resume takes: points 1 and 2 run
    assert st.post("/api/reset").status_code == 200
    assert st.post(f"/api/sweeps/{sid}/resume").status_code in (200, 202)
    s = st.wait_state(sid, {"done", "failed", "aborted"}, 60)
    assert s["state"] == "done" and s["reason"] is None, s


@pytest.mark.parametrize("fault", PERSON_FAULTS, ids=lambda f: f.name.lower())
def test_the_recovery_after_a_failed_point_does_not_clear_the_fault(st, fault):
    sid = st.post("/api/sweeps", RECOVERY_POINTS).json()["id"]
    emu = st.emulator
    # homing for the timeout (it would take 30 s of homing), the run for everything else
    playing = State.HOMING if fault == Fault.HOMING_TIMEOUT else State.RUNNING
    wait_until(lambda: emu.status().state == playing, 30, interval=0.002, what=f"point 0 {playing.name}")
    cause_mid_run(st, fault)
    c0, r0 = mark(st)
    s = st.wait_state(sid, {"done", "failed", "aborted"}, 60)
    settle(st)
    assert moved_since(st, c0, r0) is None, moved_since(st, c0, r0)
    assert emu.status().state == State.FAULT and emu.status().fault == fault
    assert s["state"] == "failed", s
    assert "did not recover" in s["reason"] and "person's reset" in s["reason"], s["reason"]
    assert [p["state"] for p in s["points"]] == ["failed", "pending"], s["points"]


def test_the_recovery_clears_its_own_e_stop_and_says_so(st):
    """The host's own e-stop (its safety path after a timeout of its own) is what a recovery may
    clear: the sweep goes on, and the recovery names it."""
    sid = st.post("/api/sweeps", TWO_POINTS).json()["id"]
    emu = st.emulator
    wait_until(lambda: emu.status().state == State.RUNNING, 30, interval=0.002, what="point 0 running")
    st.rig.driver.client.outputs_zero("test: a timeout of the host's own")
    s = st.wait_state(sid, {"done", "failed", "aborted"}, 60)
    assert s["state"] == "done" and s["reason"] == "1 point(s) failed", s
    assert "this host's own e-stop (test: a timeout of the host's own)" in st.rig.driver.last_recovery
