"""A fault latched from outside (``EmulatedPlc.latch_fault``) while a chunk of cycles is being
computed lands after that chunk: once the status says FAULT, no later cycle has a live output.

A loaded CI run saw the opposite (tests/integration/test_estop_latch.py, fault ``internal``):
the chunk begun before the latch ended after it with its outputs live, counted at cycles after
the FAULT was visible. Here a slow model step holds a chunk open while the fault is latched.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from rig.plc.interface import Fault, State
from rig.sim.testing import rig_session, wait_until


def test_a_fault_latched_mid_chunk_leaves_no_live_output_after_the_fault_shows(tmp_path):
    with rig_session(tmp_path, time_scale=1.0) as (emu, cli):
        t = np.arange(1000)
        cli.upload_tables(list((10000 * np.sin(2 * np.pi * 5 * t / 1000)).astype(int)))
        cli.start_run("single", 1000)
        wait_until(lambda: emu.status().state == State.RUNNING, 10, what="the run playing")
        inside, release = threading.Event(), threading.Event()
        advance = emu.stepper.advance

        def slow_advance(*args, **kwargs):
            out = advance(*args, **kwargs)
            if not inside.is_set():
                inside.set()
                release.wait(5)  # the chunk's outputs are made; it has not ended yet
            return out

        emu.stepper.advance = slow_advance
        try:
            assert inside.wait(10), "no chunk was stepped"
            latched = threading.Thread(target=emu.latch_fault, args=(Fault.INTERNAL,))
            latched.start()
            # mark right after the FAULT shows, as the e-stop latch tests do: while the chunk is still
            # open if the status says FAULT already (the old emulator), else once the chunk has ended
            c0 = None
            deadline = time.monotonic() + 0.3
            while time.monotonic() < deadline and c0 is None:
                if emu.status().state == State.FAULT:
                    c0 = emu.cycle_count
                time.sleep(0.001)
            release.set()
            latched.join(10)
        finally:
            emu.stepper.advance = advance
        if c0 is None:
            wait_until(lambda: emu.status().state == State.FAULT, 5, what="the fault")
            c0 = emu.cycle_count
        emu.wait_cycles(20)
        _, u1, u2 = emu.output_trace(c0)
        assert u1.size >= 20
        assert not u1.any() and not u2.any(), f"live outputs after the FAULT showed: up to {int(abs(u1).max())} counts"
