"""The emulated CPU's clock holds while its own process stands still (rig.sim.stall)."""

from __future__ import annotations

import ctypes
import threading
import time

import pytest

from rig.sim.stall import StallClock

HOLD_S = 0.8


def hold_the_interpreter(seconds: float) -> None:
    """Keep the interpreter lock for ``seconds``, as a collector pass or a compiled call would:
    a PyDLL call does not release it, so no other thread of this process runs meanwhile."""
    ctypes.PyDLL(None).usleep(int(seconds * 1e6))


def test_a_process_that_stands_still_holds_the_clock():
    clock = StallClock().start()
    try:
        time.sleep(0.05)  # the monitor is running
        c0, m0 = clock.now(), time.monotonic()
        hold_the_interpreter(HOLD_S)
        c1, m1 = clock.now(), time.monotonic()  # read before the monitor has woken: held already
        time.sleep(0.05)  # the monitor wakes and books the stall
        c2, m2 = clock.now(), time.monotonic()
    finally:
        clock.stop()
    assert m1 - m0 >= HOLD_S
    # at most the allowance (50 ms) and the few ms around the hold count; an 0.8 s stall does not
    assert c1 - c0 < m1 - m0 - 0.5, (c1 - c0, m1 - m0)
    assert c2 >= c1 and clock.stalls >= 1 and clock.held_s >= 0.5
    assert c2 - c1 == pytest.approx(m2 - m1, abs=0.06)  # running again: the clock runs with it


def test_the_clock_never_runs_backwards_across_a_stall():
    clock = StallClock().start()
    readings: list[float] = []
    done = threading.Event()

    def read():
        while not done.is_set():
            readings.append(clock.now())

    reader = threading.Thread(target=read)
    try:
        reader.start()
        for _ in range(8):  # a CI run caught the clock running back once in one stall; eight tries
            time.sleep(0.05)
            hold_the_interpreter(0.12)
        time.sleep(0.1)
    finally:
        done.set()
        reader.join()
        clock.stop()
    assert len(readings) > 100
    assert all(b >= a for a, b in zip(readings, readings[1:]))


def test_a_sleeping_process_is_not_a_stalled_one():
    """Threads that wait (the host's heartbeat stopped, a pulled cable) leave the clock running:
    the emulator's watchdog times them on the wall clock."""
    clock = StallClock().start()
    try:
        c0, m0, h0 = clock.now(), time.monotonic(), clock.held_s
        time.sleep(0.6)
        c1, m1, h1 = clock.now(), time.monotonic(), clock.held_s
    finally:
        clock.stop()
    assert c1 - c0 == pytest.approx((m1 - m0) - (h1 - h0), abs=1e-3)
    assert c1 - c0 > 0.5 or h1 - h0 > 0.05  # only a stall of this process itself is held


def test_the_monitor_period_must_be_below_the_allowance():
    with pytest.raises(ValueError, match="allowance_s"):
        StallClock(period_s=0.1, allowance_s=0.05)


def test_the_emulators_own_stall_mid_run_does_not_trip_the_watchdog():
    """The test stack's host and emulator share one process: a stall of it (a collector pass of
    200-380 ms was measured in a test worker; longer on a loaded machine) stops the heartbeat
    thread and the emulated CPU alike. A CPU 314 does not stall, so the run goes on."""
    from rig.model import command_table
    from rig.plc.interface import State
    from rig.sim.testing import rig_session, wait_until

    tab = command_table(5, 20)
    with rig_session(time_scale=1.0) as (emu, cli):
        cli.upload_tables(tab.counts)
        cli.start_run(3, tab.run_samples(10))  # 2 s of real time
        wait_until(lambda: emu.status().state == State.RUNNING, 5.0, what="RUNNING")
        hold_the_interpreter(HOLD_S)
        time.sleep(0.3)  # the cycles after the stall read the heartbeat's next beat
        st = emu.status()
        assert st.state == State.RUNNING and not emu.program.watchdog_tripped, st
        assert emu.clock.held_s >= 0.5
        # the watchdog itself is unchanged: a host that stops beating trips it (issue 24's tests time it)
        cli.stop_heartbeat()
        wait_until(lambda: emu.status().state == State.FAULT, 3.0, what="watchdog trip")
        assert emu.program.watchdog_tripped
