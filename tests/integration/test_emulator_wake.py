"""At real time the emulator's cycle thread plays idle cycles in chunks, and a write still wakes it.

Before, the thread woke once per 1 ms cycle whatever happened: a `rig demo` (or a test's stack)
cost a running `rig demo` about 0.4 of a core in all (docs/plc-interface.md). Now it wakes
once per ``WAKE_S`` with nothing to read, and at once when a control write arrives.
"""

from __future__ import annotations

import struct
import threading
import time

import snap7

from rig.plc import interface as I
from rig.sim import emulator as E
from rig.sim.emulator import EmulatedPlc


def _count_chunks(emu: EmulatedPlc) -> list[int]:
    sizes: list[int] = []
    step = emu._step_chunk

    def counted(n: int) -> None:
        sizes.append(n)
        step(n)

    emu._step_chunk = counted  # type: ignore[method-assign]
    return sizes


def test_idle_real_time_cycles_are_played_in_chunks_not_one_wake_a_cycle():
    with EmulatedPlc(time_scale=1.0) as emu:
        emu.wait_cycles(1)
        sizes = _count_chunks(emu)
        c0 = emu.cycle_count
        time.sleep(0.5)
        played = emu.cycle_count - c0
        chunks = len(sizes)
    assert played >= 200, f"only {played} cycles in 0.5 s of real time"
    # one wake a cycle would be ~500 chunks; one per WAKE_S is ~50 (a loaded machine: fewer, larger)
    assert chunks <= 0.5 / E.WAKE_S * 2 + 10, f"{chunks} chunks for {played} cycles: the thread woke every cycle"
    assert max(sizes) <= emu.max_chunk


def test_a_control_write_wakes_the_idle_thread_at_once(monkeypatch):
    """With a wait made long (5 s), a write that lands in it must be played in the chunk that
    starts right after it, not after the rest of the wait."""
    monkeypatch.setattr(E, "WAKE_S", 5.0)
    with EmulatedPlc(time_scale=1.0) as emu:
        emu.max_chunk = 100_000  # so the idle wait is the 5 s, not max_chunk cycles
        c = snap7.Client()
        c.connect("127.0.0.1", I.RACK, I.SLOT, emu.port)
        try:
            time.sleep(0.3)  # the thread has made its warm restart (OB100) and is inside a long wait
            seen = threading.Event()
            step = emu._step_chunk

            def watched(n: int) -> None:
                step(n)
                if emu._control().heartbeat == 4321:
                    seen.set()

            emu._step_chunk = watched  # type: ignore[method-assign]
            c.db_write(I.DB_CONTROL, I.CTL_HEARTBEAT, bytearray(struct.pack(">h", 4321)))
            assert seen.wait(4.0), "the write was not played within 4 s: the thread slept out its wait"
            # the cycles due since the restart were played with it, in one chunk
            assert emu.cycle_count >= 250
        finally:
            c.disconnect()
