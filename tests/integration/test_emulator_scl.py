"""The emulator running the SCL source itself (``EmulatedPlc(program="scl")``: the interpreter of
rig/plc/scl/execute.py, inputs read every cycle) instead of the twin, driven over S7 by the
service's own client: a run is homed, played sample for sample, exported, and an e-stop zeroes
the outputs in the cycle that reads it."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.model import command_table, expand_table
from rig.plc.interface import Fault, State
from rig.sim.emulator import EmulatedPlc
from rig.sim.testing import rig_session, wait_until
from rig.vibxpert.parser import parse_export


def test_a_run_through_the_emulator_running_the_scl(tmp_path):
    tab = command_table(20, 100)
    n = tab.run_samples(4)
    with rig_session(tmp_path, noise=False, program="scl") as (emu, cli):
        assert emu.program_kind == "scl"
        cli.upload_tables(tab.counts)
        run_id = cli.start_run(3, n)
        st = cli.wait_done(20)
        assert st.state == State.DONE and st.sample_index == n and st.run_id == run_id
        # the emulator notes a run's end in its cycle thread, a cycle or so after the PLC's DONE is read
        first = wait_until(lambda: next((r for r in emu.runs if r.run_id == run_id), None), 5.0,
                           what="the emulator's record of the run").first_cycle
        cyc, u1, u2 = emu.output_trace(first - 5)
        played = (cyc >= first) & (cyc < first + n)
        assert np.array_equal(u1[played], expand_table(tab.counts, n))  # sample 0 in the first RUNNING cycle
        assert np.array_equal(u2[played], expand_table(tab.counts, n))
        assert not np.any(u1[cyc >= first + n])
        assert emu.stepper.samples_played == n
        export = parse_export(emu.wait_for_export(run_id))
        assert len(export.values) > 0
        # a second run, e-stopped while it plays: both outputs 0 from the cycle that read the e-stop
        cli.start_run(3, 100 * n)
        wait_until(lambda: emu.program.state == State.RUNNING, 10.0, what="RUNNING")
        cli.estop()
        st = wait_until(lambda: (s := cli.status()).state == State.FAULT and s, 2.0, what="FAULT")
        assert st.fault == Fault.ESTOP and emu.outputs == (0, 0)
        write = next(w for w in reversed(emu.control_writes()) if w.start == 4)
        cyc, u1, u2 = emu.output_trace(write.cycle)
        assert len(cyc) and not np.any(u1) and not np.any(u2)


def test_program_must_be_twin_or_scl():
    with pytest.raises(ConfigError, match="'twin' or 'scl'"):
        EmulatedPlc(program="stl")
    with pytest.raises(ConfigError, match="HOMING_MIN"):
        EmulatedPlc(program="scl", homing_cycles=10)
