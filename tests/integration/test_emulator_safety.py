"""The safety fixes of issue 18, over S7 against the emulator: TIME_TCK wrap, homing, warm restart in VERIFY.

The cycle-exact rules are pinned in tests/unit/test_plc_program.py; these show that the emulator feeds
the program what a CPU 314 would (TIME_TCK, the SM331 position, the end stops) and that a host sees
the result through the DBs.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rig.model import command_table
from rig.plc import interface as I
from rig.plc.errors import PlcFault
from rig.plc.interface import CommandResult, Fault, State, StatusFlags
from rig.sim.testing import rig_session, wait_until
from tests.integration.test_emulator import Raw


@pytest.mark.serial
def test_a_heartbeat_lost_just_before_the_time_tck_wrap_trips_the_watchdog_after_it():
    """TIME_TCK wraps at 2**31 ms (24.8 days in RUN). The emulated CPU starts 1.5 s before that."""
    with rig_session(time_scale=1.0, tick_offset_ms=2**31 - 1500) as (emu, cli):
        cli.upload_tables(command_table(20, 5).counts)
        cli.start_run("single", 20000)
        # The beats stop by themselves at the first beat due after 2**31 - 250 (the lease's gate),
        # so the last one lands ~250-350 ms before the wrap; a test thread polling the tick to call
        # stop_heartbeat() would add its own scheduling delay on a busy machine.
        closed = threading.Event()  # latched: after the wrap the tick is small again

        def gate() -> bool:
            if emu.tick() >= 2**31 - 250:
                closed.set()
            return not closed.is_set()

        cli.beat_gate = gate
        wait_until(closed.is_set, 3.0, what="the beats stopped 250 ms before the wrap")
        with pytest.raises(PlcFault, match="watchdog") as exc:
            cli.wait_done(3.0)
        assert emu.tick() < 2000  # it tripped after the wrap (a tick of about 2**31 would mean before)
        st = exc.value.status
        assert st.fault == Fault.WATCHDOG and st.watchdog_tripped and st.outputs_zero
        last_beat = [w for w in emu.control_writes() if w.start == I.CTL_HEARTBEAT][-1]
        cyc, u1, _ = emu.output_trace(last_beat.cycle)
        assert 400 <= int(cyc[u1 != 0].max()) - last_beat.cycle <= 800  # live for ~500 ms after the last beat


def test_warm_restart_during_verify_drops_the_verify_and_a_new_one_passes():
    table = ((np.arange(2000) * 37) % 55297 - 27648).astype(np.int16)
    with rig_session(client=False, time_scale=1.0, checksum_words_per_cycle=2) as (emu, _):
        raw = Raw(emu.port)
        try:
            raw.tables(table, table)
            raw.w(I.DB_CONTROL, I.CTL_TABLE_LENGTH, ">h", len(table))
            seq = raw.command(I.Command.VERIFY)  # 1000 cycles of the OB1 engine at 2 words per ms
            wait_until(lambda: raw.status().flags & StatusFlags.VERIFY_BUSY, 1.0, what="VERIFY busy")
            emu.set_cpu_mode("STOP")
            time.sleep(0.05)
            emu.set_cpu_mode("RUN")
            st = wait_until(lambda: (s := raw.status()) and not s.flags & StatusFlags.VERIFY_BUSY and s, 1.0,
                            what="OB100 cleared the VERIFY")
            assert st.command_ack != seq
            time.sleep(1.2)  # longer than the whole pass: the interrupted VERIFY is never acknowledged
            st = raw.status()
            assert st.command_ack != seq and st.checksum_length == 0
            again = raw.wait_ack(raw.command(I.Command.VERIFY), timeout=3.0)
            assert again.command_result == CommandResult.OK and again.checksum_length == 2000
            assert again.checksum1 == again.checksum2 == I.table_checksum(table)
        finally:
            raw.close()


def test_homing_drives_a_displaced_piston_back_with_the_p_controller():
    with rig_session(time_scale=0.0, homing_physics=True) as (emu, cli):
        cli.upload_tables(command_table(50, 20).counts)
        emu.stepper.state[0] = 0.010  # 10 mm off centre (the thread leaves the model alone in IDLE)
        assert emu.position_counts() == 5530
        c0 = emu.cycle_count
        rid = cli.start_run("single", 100)
        cli.wait_done(10.0, rid)
        first = emu.runs[-1].first_cycle
        cyc, u1, u2 = emu.output_trace(c0)
        homing = u1[(cyc >= c0) & (cyc < first)]
        homing = homing[np.flatnonzero(homing)[0]:]  # from the START cycle on
        assert homing[0] == -I.HOMING_CLAMP_COUNTS  # -4 * 5530 clamped to -1 V
        assert abs(int(homing[-1])) <= I.HOMING_GAIN * I.HOMING_TOL_COUNTS  # centred when the run started
        assert len(homing) > I.HOMING_MIN_CYCLES  # it took longer than the minimum
        assert not np.any(u2[(cyc >= c0) & (cyc < first)])  # valve 2 stays at 0 while homing


def test_homing_centres_through_a_spool_overlap_that_stalled_the_plain_p_controller():
    """0.08 mm overlap = 0.8 V: the P law alone stopped the piston 552 counts (1 mm) off centre and
    homing timed out; the deadband compensation outside half the tolerance drives it home."""
    with rig_session(time_scale=0.0, homing_physics=True, effects={"spool_overlap": 8e-5}) as (emu, cli):
        cli.upload_tables(command_table(50, 20).counts)
        emu.stepper.state[0] = 0.004  # 4 mm off centre
        rid = cli.start_run("single", 10)
        st = cli.wait_done(60.0, rid)
        assert st.state == State.DONE and st.fault == Fault.NONE
        run = emu.runs[-1]
        cyc, u1, _ = emu.output_trace(0)
        homing = u1[cyc < run.first_cycle]
        homing = homing[np.flatnonzero(homing)[0]:]  # from the START cycle on
        assert homing[0] == -I.HOMING_CLAMP_COUNTS and np.all(homing <= 0)  # 1 V inwards, never past the centre
        assert len(homing) > 2 * I.HOMING_MIN_CYCLES  # it did have to move the piston (2.4 mm/s through the overlap)


def test_a_run_into_the_limit_switch_faults_and_homing_leaves_it_and_centres():
    with rig_session(time_scale=0.0, homing_physics=True) as (emu, cli):
        cli.upload_tables(np.full(10, 2765, np.int16))  # 1 V on valve 1: towards the + end
        rid = cli.start_run("single", 20000)
        with pytest.raises(PlcFault, match="end stop") as exc:
            cli.wait_done(60.0, rid)
        assert exc.value.status.fault == Fault.END_STOP and exc.value.status.outputs_zero
        x = float(emu.stepper.state[0])
        assert emu.limit_switch_m <= x < emu.params.stroke / 2  # it stopped on the switch, inside the stroke
        assert emu.position_counts() >= I.HOMING_ESCAPE_COUNTS and not emu.inputs().end_stop_ok
        cli.reset()
        cli.upload_tables(np.zeros(10, np.int16))
        rid = cli.start_run("single", 1)
        st = cli.wait_done(60.0, rid)
        assert st.state == State.DONE and abs(emu.stepper.state[0]) < x  # left the switch
        assert emu.inputs().end_stop_ok


@pytest.mark.parametrize("code", [I.AI_UNDERFLOW, I.AI_OVERFLOW])
def test_a_transducer_wire_break_faults_homing_with_outputs_zero(code):
    with rig_session(time_scale=0.0) as (emu, cli):
        cli.upload_tables(command_table(50, 20).counts)
        emu.position_override = code
        cli.start_run("single", 100)
        with pytest.raises(PlcFault, match="wire break") as exc:
            cli.wait_done(5.0)
        assert exc.value.status.fault == Fault.SENSOR and exc.value.status.outputs_zero
        assert emu.runs == [] and emu.outputs == (0, 0)


def test_an_ob35_overrun_faults_the_run():
    with rig_session(time_scale=1.0) as (emu, cli):
        cli.upload_tables(command_table(20, 20).counts)
        cli.start_run("single", 5000)
        wait_until(lambda: cli.status().state == State.RUNNING, 2.0, what="RUNNING")
        emu.inject_overrun()
        with pytest.raises(PlcFault, match="overran") as exc:
            cli.wait_done(2.0)
        assert exc.value.status.fault == Fault.OVERRUN and exc.value.status.overruns == 1
        assert emu.outputs == (0, 0)
