"""The runner's lease on the heartbeat (issue 14): the heartbeat beats only while the sweep's own
loop shows that it is alive, so a hung runner lets the PLC's watchdog zero the outputs."""

from __future__ import annotations

import threading
import time

import pytest

from rig.plc.interface import Fault, State, StatusFlags
from rig.settings import SweepSettings
from rig.sweep.lease import Lease
from tests.stack import rig_stack

pytestmark = pytest.mark.timeout(240)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.mark.serial
def test_the_lease_is_alive_only_while_its_holder_stamps_within_the_bound():
    clock = Clock()
    lease = Lease(0.5, clock=clock)
    assert lease.alive() and lease.age_s() is None  # no sweep holds it: it does not hold the heartbeat back
    lease.hold()
    clock.t += 0.5
    assert lease.alive()
    clock.t += 0.01
    assert not lease.alive() and lease.expired_count == 1
    lease.stamp()
    assert lease.alive() and lease.age_s() == 0.0
    clock.t += 0.6
    assert not lease.alive() and lease.expired_count == 2
    lease.release()
    assert lease.alive()


def test_stamps_from_another_thread_do_not_count():
    clock = Clock()
    lease = Lease(0.5, clock=clock)
    lease.hold()
    clock.t += 1.0
    t = threading.Thread(target=lease.stamp)
    t.start()
    t.join()
    assert not lease.alive()
    t = threading.Thread(target=lease.release)  # nor may another thread release it
    t.start()
    t.join()
    assert not lease.alive()
    with pytest.raises(ValueError, match="lease bound"):
        Lease(0)


def wait_until(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"{what}: not within {timeout} s")


def test_a_hung_runner_stops_the_heartbeat_and_the_watchdog_zeroes_the_outputs(tmp_path):
    """The runner's thread is hung on purpose while the PLC plays a run (a hook in its wait). The
    heartbeat must stop once the lease is stale, the emulated PLC's watchdog trip, and the outputs
    go to 0 long before the run would have ended. Released, the sweep records the point as failed
    and stops: the watchdog fault waits for a person's reset (issue 24); after it a sweep runs."""
    settings = SweepSettings(export_timeout_s=10, recover_timeout_s=20, lease_s=1.0)
    with rig_stack(tmp_path, time_scale=1.0, sweep_settings=settings) as st:
        emu, runner = st.emulator, st.rig.runner
        client = st.rig.driver.client
        release = threading.Event()
        hung = threading.Event()

        def hang_once_the_run_plays():
            if not hung.is_set() and emu.status().state == State.RUNNING and emu.outputs != (0, 0):
                hung.set()
                release.wait(60)  # the runner's thread stops here: no more stamps

        runner.on_tick = hang_once_the_run_plays
        # 5 Hz, 20 periods: the single run plays 4 s, far longer than lease + watchdog
        sid = st.post("/api/sweeps", {"frequencies_hz": [5, 40], "commands_pct": [60], "periods": 20}).json()["id"]
        wait_until(hung.is_set, 60, "the runner hung while the run plays")
        c0 = emu.cycle_count
        wait_until(lambda: emu.status().state == State.FAULT, 10, "watchdog trip")
        status = emu.status()
        assert status.fault == Fault.WATCHDOG and status.flags & StatusFlags.WATCHDOG_TRIPPED
        assert emu.outputs == (0, 0)
        assert status.sample_index < status.run_samples  # zeroed mid-run, not by the run's end
        assert runner.lease.expired_count >= 1 and not client.heartbeat_running
        n_trip = client.heartbeats_sent
        time.sleep(0.5)
        assert client.heartbeats_sent == n_trip  # no beat at all while the runner stays hung
        assert emu.cycle_count > c0
        release.set()
        runner.on_tick = None
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=120)
        assert s["state"] == "failed", s["reason"]
        assert "did not recover" in s["reason"] and "fault watchdog" in s["reason"] and "person's reset" in s["reason"]
        p0 = s["points"][0]
        assert p0["state"] == "failed" and "watchdog" in p0["reason"], p0["reason"]
        assert s["points"][1]["state"] == "pending"
        assert emu.outputs == (0, 0) and emu.status().fault == Fault.WATCHDOG
        assert st.post("/api/reset").status_code == 200  # a person's reset: the rig runs again
        sid2 = st.post("/api/sweeps", {"frequencies_hz": [40], "commands_pct": [60], "periods": 6}).json()["id"]
        assert st.wait_state(sid2, {"done", "failed", "aborted"}, timeout=120)["state"] == "done"
