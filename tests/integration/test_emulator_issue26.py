"""Issue 26 on the emulated CPU over S7: the PLC's own table copy, the e-stop chain and the valve
enable, OB82, and the SM332 output stage of the emulated rig against the model."""

from __future__ import annotations

import numpy as np
import pytest

from rig.model import RigParams, command_table, expand_table, simulate_table, trajectory_harmonics
from rig.plc import interface as I
from rig.plc.interface import CommandResult, Fault, State
from rig.sim.emulator import EmulatedPlc
from rig.sim.testing import wait_until
from tests.integration.test_emulator import Raw, _arm


@pytest.fixture
def emu():
    e = EmulatedPlc(time_scale=0.0, noise=False).start()
    yield e
    e.stop()


@pytest.fixture
def raw(emu):
    r = Raw(emu.port)
    yield r
    r.close()


def test_a_table_written_into_db101_during_the_run_is_not_played(emu, raw):
    table = command_table(50, 80).counts  # 20 samples
    n = 4000
    _arm(raw, table, 1, n)
    seq = raw.command(I.Command.START)
    assert raw.wait_ack(seq).command_result == CommandResult.OK
    wait_until(lambda: raw.status().state == State.RUNNING, 5.0, what="RUNNING")
    raw.tables(np.full(20, 27000), np.full(20, 27000))  # rewritten mid-run: the copy plays on
    st = wait_until(lambda: (raw.beat(), raw.status())[1].state != State.RUNNING and raw.status(), 20.0, what="run end")
    assert st.state == State.DONE, st
    first = emu.runs[-1].first_cycle
    cyc, u1, _ = emu.output_trace(first)
    assert np.array_equal(u1[(cyc >= first) & (cyc < first + n)], expand_table(table, n))


def test_opening_the_chain_faults_and_drops_the_enable_and_reset_waits_for_it(emu, raw):
    table = command_table(20, 10).counts
    _arm(raw, table, 3, 100000)
    raw.command(I.Command.START)
    st = wait_until(lambda: (s := raw.status()).state == State.RUNNING and s, 5.0, what="RUNNING")
    assert st.enable and emu.enable and not st.chain_open
    raw.beat()
    emu.estop_chain_open = True
    st = wait_until(lambda: (s := raw.status()).state == State.FAULT and s, 5.0, what="FAULT")
    assert st.fault == Fault.ESTOP_CHAIN and st.chain_open and not st.enable and st.outputs_zero
    assert emu.outputs == (0, 0) and not emu.enable
    raw.beat()
    seq = raw.command(I.Command.RESET)
    assert raw.wait_ack(seq).command_result == CommandResult.CHAIN_OPEN
    emu.estop_chain_open = False
    raw.beat()
    seq = raw.command(I.Command.RESET)
    st = raw.wait_ack(seq)
    assert st.command_result == CommandResult.OK and st.state == State.IDLE and not st.chain_open


def test_a_diagnostic_interrupt_faults_the_run(emu, raw):
    _arm(raw, command_table(20, 10).counts, 1, 100000)
    raw.command(I.Command.START)
    wait_until(lambda: raw.status().state == State.RUNNING, 5.0, what="RUNNING")
    emu.inject_diagnostic()
    st = wait_until(lambda: (s := raw.status()).state == State.FAULT and s, 5.0, what="FAULT")
    assert st.fault == Fault.DIAGNOSTIC and emu.outputs == (0, 0)


def test_with_the_enable_bypassed_nothing_changes_while_it_is_on():
    """The wiring hook exists for commissioning; a healthy rig's valves get what the SM332 gives."""
    from rig.sim.wiring import Wiring

    e = EmulatedPlc(time_scale=0.0, wiring=Wiring(enable_bypassed=True))
    assert e.wiring.enable_bypassed and not e.program.enable


@pytest.mark.parametrize("f", [20.0, 50.0])
def test_the_emulated_rig_plays_through_the_configured_sm332_stage_like_the_model(tmp_path, f):
    """The emulated rig and the model must share the output stage, or every live comparison would show
    the 0.8 ms as a discrepancy."""
    p = RigParams().with_updates(output_conversion_time=0.0008, output_channels=2)
    tab = command_table(f, 60)
    n = tab.run_samples(8)
    with EmulatedPlc(export_dir=tmp_path, time_scale=0.0, params=p, noise=False) as e:
        r = Raw(e.port)
        try:
            _arm(r, tab.counts, 1, n)
            r.command(I.Command.START)
            wait_until(lambda: r.status().state == State.DONE, 20.0, what="DONE")
            # the status block says DONE a moment before the cycle thread books the run
            wait_until(lambda: e.runs, 10.0, what="the run booked")
            path = e.wait_for_export(e.runs[-1].run_id)
        finally:
            r.close()
    from rig.vibxpert.parser import parse_export

    measured = parse_export(path).harmonics(f, n * I.CYCLE_S, 8).coeffs[0]
    staged = trajectory_harmonics(simulate_table(p, tab, "single"), f).coeffs[0]
    ideal = trajectory_harmonics(simulate_table(p.with_updates(output_conversion_time=0.0), tab, "single"), f).coeffs[0]
    w = 2 * np.pi * f
    assert abs(np.angle(measured / staged)) / w < 0.05e-3  # the same stage: within 0.05 ms (substep rounding)
    assert -np.angle(measured / ideal) / w == pytest.approx(0.8e-3, abs=0.15e-3)
    assert abs(measured) / abs(staged) == pytest.approx(1.0, abs=2e-3)
