"""Edges of the PLC program's twin that mutation testing found unpinned (issue 17, ``make mutate``).

Each test names what the SCL must do there (rig/plc/s7/ehes_rig.scl follows the twin). Pure state
machine, cycle by cycle, with the Bench of tests/unit/test_plc_program.py.
"""

from __future__ import annotations

import pytest

from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusFlags
from rig.sim.program import JOB_VERIFY, RUN_ABORTED, Inputs, PlcProgram
from tests.unit.test_plc_program import TABLE, Bench, tables


def running_bench(run_samples: int = 1000) -> Bench:
    b = Bench()
    b.set(run_samples=run_samples)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 2000)
    return b


# ---------------------------------------------------------------- a fault from outside the program logic
def test_a_fault_raised_during_a_run_aborts_it_and_zeroes_the_outputs_and_the_trigger():
    b = running_bench()
    b.cycle(1)  # sample 1 of the table is playing, inside the trigger's 10 cycles
    assert (b.prog.out1, b.prog.trigger) == (int(TABLE[1]), True)
    events = b.prog.raise_fault(Fault.INTERNAL)
    assert events == [RUN_ABORTED]
    assert (b.prog.state, b.prog.fault) == (State.FAULT, Fault.INTERNAL)
    assert (b.prog.out1, b.prog.out2, b.prog.trigger) == (0, 0, False)
    st = b.prog.status_block()
    assert (st.out1, st.out2) == (0, 0)


def test_a_fault_raised_while_homing_aborts_it_and_in_idle_aborts_nothing():
    b = Bench()
    b.start()
    assert b.prog.raise_fault(Fault.END_STOP) == [RUN_ABORTED] and b.prog.state == State.FAULT
    idle = PlcProgram()
    assert idle.raise_fault(Fault.INTERNAL) == []
    assert (idle.state, idle.fault, idle.out1, idle.out2, idle.trigger) == (State.FAULT, Fault.INTERNAL, 0, 0, False)
    done = running_bench(run_samples=5)
    done.until(lambda p: p.state == State.DONE, 100)
    assert done.prog.raise_fault(Fault.INTERNAL) == []  # a finished run is not aborted


def test_a_second_fault_keeps_the_first_as_the_cause():
    b = running_bench()
    b.prog.raise_fault(Fault.INTERNAL)
    b.prog.raise_fault(Fault.END_STOP)
    assert b.prog.fault == Fault.INTERNAL


# ---------------------------------------------------------------- OB100, warm restart
@pytest.mark.parametrize("moving", ["homing", "running"])
def test_a_warm_restart_of_a_moving_program_reports_the_run_aborted(moving):
    b = Bench()
    b.set(run_samples=1000)
    b.start()
    if moving == "running":
        b.until(lambda p: p.state == State.RUNNING, 2000)
    assert b.prog.startup(b.ctrl, 0, b.inputs) == [RUN_ABORTED]
    assert b.prog.fault == Fault.CPU_RESTART and (b.prog.out1, b.prog.out2, b.prog.trigger) == (0, 0, False)
    idle = Bench()
    idle.cycle(3)
    assert idle.prog.startup(idle.ctrl, 0, idle.inputs) == [] and idle.prog.state == State.IDLE


def test_a_verify_dropped_by_a_warm_restart_publishes_no_checksums():
    """The engine may finish the old request after OB100, but nobody asked for it any more: the status
    DB keeps the checksums it had (none here), so the host cannot take them for a verification."""
    b = Bench(checksum_words_per_cycle=1)
    b.cycle(2)
    b.set(table_length=4)
    b.command(Command.VERIFY)
    b.cycle()
    b.prog.startup(b.ctrl, 0, b.inputs)
    b.tick = 0
    b.cycle(20)  # the engine has long finished the 4 words
    st = b.prog.status_block()
    assert (st.checksum1, st.checksum2, st.checksum_length) == (0, 0, 0)
    assert not st.flags & StatusFlags.VERIFY_BUSY and not b.prog.busy


# ---------------------------------------------------------------- homing off an open end stop
@pytest.mark.parametrize("sign", [1, -1])
def test_homing_may_leave_an_open_end_stop_it_started_on_exactly_at_the_escape_position(sign):
    b = Bench()
    b.inputs = Inputs.on_end_stop(sign * I.HOMING_ESCAPE_COUNTS)
    b.start()
    b.cycle(5)
    assert b.prog.state == State.HOMING and b.prog.fault == Fault.NONE
    b.inputs = Inputs.on_end_stop(sign * (I.HOMING_ESCAPE_COUNTS + I.HOMING_TOL_COUNTS))
    b.cycle()
    assert b.prog.state == State.HOMING  # no further out than its start plus the tolerance
    b.inputs = Inputs.on_end_stop(sign * (I.HOMING_ESCAPE_COUNTS + I.HOMING_TOL_COUNTS + 1))
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP


# ---------------------------------------------------------------- the status word's flags, together
def test_the_status_flags_add_up_watchdog_then_estop_then_a_verify():
    b = Bench(checksum_words_per_cycle=1)
    b.set(run_samples=10**5)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 2000)
    b.beating = False  # the host falls silent: WATCHDOG_MS cycles later the run faults
    b.until(lambda p: p.state == State.FAULT, I.WATCHDOG_MS + 200)
    assert b.prog.fault == Fault.WATCHDOG
    assert b.prog.status_block().flags == StatusFlags.WATCHDOG_TRIPPED  # the heartbeat is stale too
    b.set(estop=1)
    b.cycle()
    assert b.prog.status_block().flags == StatusFlags.WATCHDOG_TRIPPED | StatusFlags.ESTOP_ACTIVE
    b.command(Command.VERIFY)  # allowed in FAULT: the checksums of the tables, e-stop or not
    b.cycle()
    assert b.prog.verify_busy
    assert b.prog.status_block().flags == (StatusFlags.WATCHDOG_TRIPPED | StatusFlags.ESTOP_ACTIVE
                                           | StatusFlags.VERIFY_BUSY)
    b.beating = True
    b.beat()
    b.cycle()
    assert b.prog.status_block().flags == (StatusFlags.WATCHDOG_TRIPPED | StatusFlags.ESTOP_ACTIVE
                                           | StatusFlags.VERIFY_BUSY | StatusFlags.HEARTBEAT_OK)


# ---------------------------------------------------------------- the emulator's fast path and the OB1 engine
def test_an_idle_program_verifying_may_play_exactly_up_to_the_engines_publish():
    """cycles_available is the emulator's fast path: while a VERIFY sums 300 words at 1 word a
    cycle, the cycles up to the publish can be played at once, and not one more (the ack is due)."""
    b = Bench(checksum_words_per_cycle=1)
    b.cycle(2)
    b.set(table_length=300)
    b.command(Command.VERIFY)
    b.cycle()  # the VERIFY is taken and the engine has summed 1 word
    assert b.prog.verify_busy and b.prog.engine.cycles_left() == 299
    assert b.prog.cycles_available(1000) == 299
    b.prog.begin_cycle(b.ctrl, b.tick, lambda n: (bytes(2 * n), bytes(2 * n)), b.inputs)
    b.prog.end_cycles(299, 0, 0, lambda n: (bytes(2 * n), bytes(2 * n)))
    assert b.prog.engine.cycles_left() == 0  # published: the next cycle acknowledges
    b.prog.begin_cycle(b.ctrl, b.tick + 300, tables, b.inputs)
    assert not b.prog.verify_busy and b.prog.command_result == CommandResult.OK
    assert b.prog.cycles_available(1000) == 1000  # idle, nothing pending: any number of cycles


def test_homing_with_its_checksum_done_plays_up_to_the_next_homing_decision_at_once():
    b = Bench()
    b.start()  # START taken: first homing cycle, the 4-word checksum summed at the end of it
    b.cycle()
    assert b.prog.state == State.HOMING and b.prog.engine.cycles_left() == 0
    # centred at 0 since 2 cycles: the next decision is the 50th centred cycle
    assert b.prog.cycles_available(1000, inputs_constant=True) == 1 + I.HOMING_CENTRED_CYCLES - 2


def test_a_slow_checksum_ends_chunked_homing_in_the_same_cycle_as_cycle_by_cycle():
    """A 333-word table at 1 word a cycle: the checksum, not the homing minimum, decides when the run
    may start; the fast path must stop at the cycle its publish is seen."""
    def homing_end(chunked: bool) -> tuple[int, State]:
        b = Bench(checksum_words_per_cycle=1)
        b.set(table_length=333)
        b.start()
        cycles = 0
        while b.prog.state == State.HOMING and cycles < 2000:
            b.beat()
            b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)
            if b.prog.state != State.HOMING:
                break
            k = b.prog.cycles_available(50, inputs_constant=True) if chunked else 1
            b.prog.end_cycles(k, b.prog.homing_output, 0, tables)
            b.tick += k
            cycles += k
        return cycles, b.prog.state

    exact = homing_end(False)
    assert exact[0] >= 333 - 1 and exact[1] != State.HOMING  # start() played the first homing cycle
    assert homing_end(True) == exact


def test_a_verify_just_taken_may_play_the_whole_sum_at_once_and_no_more():
    """The cycle that takes the VERIFY has only requested the sum: 301 words at 2 words a cycle are
    151 cycles, the last of which publishes."""
    b = Bench(checksum_words_per_cycle=2)
    b.cycle(2)
    b.set(table_length=301)
    b.command(Command.VERIFY)
    b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)  # OB35 takes the command; OB1 has not run
    assert b.prog.verify_busy and b.prog.engine.cycles_left() == 151
    assert b.prog.cycles_available(1000) == 151


# ---------------------------------------------------------------- a new program (power-up DB values), before and in its first cycles
def test_a_new_program_has_the_trigger_low_and_counts_no_overrun():
    prog = PlcProgram()
    assert prog.trigger is False and (prog.out1, prog.out2) == (0, 0)  # Q4.0 low before the first cycle
    assert prog.status_block().overruns == 0


def test_an_untouched_control_db_is_no_command_in_the_first_cycles():
    b = Bench()
    b.cycle(3)
    st = b.prog.status_block()
    assert (st.command_ack, st.command_result, st.state) == (0, CommandResult.OK, State.IDLE)


def test_a_new_program_sees_no_heartbeat_until_it_changes():
    b = Bench()
    b.beating = False  # the control DB's heartbeat word stays at its power-up 0
    b.cycle(3)
    assert not b.prog.heartbeat_ok
    seq = b.command(Command.START)
    b.cycle()
    assert (b.prog.command_ack, b.prog.command_result) == (seq, CommandResult.NO_HEARTBEAT)
    assert b.prog.state == State.IDLE


def test_a_verify_in_the_programs_very_first_cycle_is_summed_and_acknowledged():
    b = Bench()
    seq = b.command(Command.VERIFY)  # written before the first OB35 cycle (no OB100 in between)
    b.until(lambda p: p.command_ack == seq, 50)
    st = b.prog.status_block()
    assert st.command_result == CommandResult.OK and st.checksum1 == I.table_checksum(TABLE)


@pytest.mark.parametrize("table_length,valve_mask", [(1, 1), (1, 2), (4, 2), (4, 3), (2000, 2)])
def test_start_takes_every_valve_mask_and_a_one_sample_table(table_length, valve_mask):
    b = Bench()
    b.set(table_length=table_length, valve_mask=valve_mask)
    b.start()  # asserts START was acknowledged OK and homing began
    assert (b.prog.valve_mask, b.prog.table_length) == (valve_mask, table_length)


# ---------------------------------------------------------------- STOP, RESET and VERIFY acknowledgements
def test_stop_is_acknowledged_ok_in_every_state():
    b = Bench()
    b.cycle(2)
    seq = b.command(Command.STOP)  # idle: nothing to stop, still acknowledged
    b.cycle()
    assert (b.prog.command_ack, b.prog.command_result, b.prog.state) == (seq, CommandResult.OK, State.IDLE)
    b.start()
    seq = b.command(Command.STOP)
    b.cycle()
    assert (b.prog.command_ack, b.prog.command_result, b.prog.state) == (seq, CommandResult.OK, State.IDLE)


@pytest.mark.parametrize("command", [Command.RESET, Command.VERIFY])
def test_reset_and_verify_while_moving_are_refused_with_their_own_sequence_and_the_run_goes_on(command):
    b = Bench()
    b.set(run_samples=10**5)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 2000)
    seq = b.command(command)
    b.cycle()
    assert (b.prog.command_ack, b.prog.command_result) == (seq, CommandResult.BAD_STATE)
    assert b.prog.state == State.RUNNING and b.prog.fault == Fault.NONE


def test_reset_after_a_watchdog_trip_clears_the_flag():
    b = Bench()
    b.set(run_samples=10**5)
    b.start()
    b.beating = False
    b.until(lambda p: p.state == State.FAULT, I.WATCHDOG_MS + 200)
    assert b.prog.status_block().flags & StatusFlags.WATCHDOG_TRIPPED
    b.beating = True
    seq = b.command(Command.RESET)
    b.cycle()
    assert (b.prog.command_ack, b.prog.command_result, b.prog.state, b.prog.fault) == (
        seq, CommandResult.OK, State.IDLE, Fault.NONE)
    assert b.prog.watchdog_tripped is False and not b.prog.status_block().flags & StatusFlags.WATCHDOG_TRIPPED


def test_a_verify_of_a_one_sample_table_is_taken():
    b = Bench()
    b.cycle(2)
    b.set(table_length=1)
    seq = b.command(Command.VERIFY)
    b.until(lambda p: p.command_ack == seq, 20)
    assert b.prog.command_result == CommandResult.OK and b.prog.checksum_length == 1


def test_the_checksum_jobs_sequence_is_an_int_that_wraps_to_1_and_is_never_0():
    """CsSeq (DB103) is an INT like the command sequence: 1..32767, then 1 again."""
    prog = PlcProgram()
    seen = []
    for _ in range(32767 + 3):
        prog._new_job(JOB_VERIFY, 4)
        seen.append(prog.engine.req_seq)
    assert seen[:3] == [1, 2, 3] and seen[32766] == 32767 and seen[32767:] == [1, 2, 3]
    assert min(seen) == 1 and max(seen) == 32767


def test_a_run_that_ends_in_the_cycle_a_command_arrives_still_reports_its_end():
    b = Bench()
    b.set(run_samples=5)
    b.start()
    b.until(lambda p: p.state == State.RUNNING and p.sample_index == 5, 2000)
    b.command(Command.STOP)  # arrives in the cycle that sees the last sample played
    events = b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)
    assert events == ["run_done"] and b.prog.state == State.DONE


def test_the_fast_path_stops_at_the_trigger_end_the_homing_minimum_and_the_timeout():
    b = Bench()
    b.set(run_samples=1000)
    b.start()
    b.until(lambda p: p.state == State.RUNNING and p._trigger_left == 1, 2000)
    assert b.prog.cycles_available(50) == 1  # the trigger's last cycle: Q4.0 falls after it
    near_min = Bench()
    near_min.start()
    near_min.until(lambda p: p._homing_left == 1 and p._homing_centred >= I.HOMING_CENTRED_CYCLES, 2000)
    assert near_min.prog.cycles_available(1000, inputs_constant=True) == 2  # the minimum ends next cycle
    off = Bench()
    off.inputs = Inputs(position=3000)  # never centred: only the timeout ends the homing
    off.jitter = True  # a live transducer (a frozen reading faults after FROZEN_CYCLES)
    off.start()
    off.until(lambda p: p._homing_time == I.HOMING_MAX_CYCLES - 3, I.HOMING_MAX_CYCLES)
    assert off.prog.cycles_available(1000, inputs_constant=True) == 4


def test_with_one_cycle_of_a_checksum_pass_left_the_fast_path_plays_one_cycle():
    b = Bench(checksum_words_per_cycle=1)
    b.cycle(2)
    b.set(table_length=3)
    b.command(Command.VERIFY)
    b.cycle(2)  # taken, and 2 of the 3 words summed
    b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)
    assert b.prog.verify_busy and b.prog.engine.cycles_left() == 1
    assert b.prog.cycles_available(1000) == 1



def _homing_cycles_in_chunks(chunk: int, position_before: int, cycles_before: int) -> tuple[int, list[int]]:
    """Homing with the transducer at ``position_before`` for its first ``cycles_before`` cycles, then
    at the centre, played as the emulator plays it in real time: ``cycles_available(chunk)`` cycles at
    once (its ``todo`` can be any number up to 50), no chunk across a change of the position.
    Returns the number of homing cycles and the homing output of each."""
    b = Bench()
    b.inputs = Inputs(position=position_before if cycles_before else 0)
    b.start()  # the START cycle is the first homing cycle
    outputs = [b.prog.homing_output]
    while len(outputs) < 1000:
        b.inputs = Inputs(position=position_before if len(outputs) < cycles_before else 0)
        b.beat()
        b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)
        if b.prog.state != State.HOMING:
            assert b.prog.state == State.RUNNING
            return len(outputs), outputs
        k = b.prog.cycles_available(chunk, inputs_constant=True)
        if len(outputs) < cycles_before:
            k = min(k, cycles_before - len(outputs))
        b.prog.end_cycles(k, b.prog.homing_output, 0, tables)
        outputs += [b.prog.homing_output] * k
        b.tick += k
    raise AssertionError("homing did not end")


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 49, 50])
def test_homing_played_in_chunks_of_any_size_lasts_its_minimum_like_the_scl(chunk):
    """Centred throughout, with a checksum done in the first cycle: the SCL homes for exactly
    HOMING_MIN_CYCLES cycles and the run starts in the next. The fast path dropped its stop at the
    minimum when a chunk ended one cycle before it (HomingLeft = 0 after step 6): in chunks of 2 the
    run started at cycle 101, in chunks of 7 at cycle 106 (fixed in cycles_available)."""
    assert _homing_cycles_in_chunks(chunk, 0, 0) == (I.HOMING_MIN_CYCLES, [0] * I.HOMING_MIN_CYCLES)


@pytest.mark.parametrize("chunk", [1, 2, 7, 49, 50])
def test_homing_played_in_chunks_ends_at_the_50th_centred_cycle_like_the_scl(chunk):
    """Off centre (400 counts, outside the 277 tolerance) for 120 cycles, past the minimum, then
    centred: the SCL's 50th centred cycle is cycle 170, and the run starts in the next. The fast path
    dropped its stop at the centred count when a chunk began on exactly the 50th (chunks of 7: centred
    1, 8, ..., 50; of 49: 1, 50) and the run started up to a chunk late."""
    off = 120
    assert off > I.HOMING_MIN_CYCLES
    # step 6 outside the band: -4 * 400 - 2212 counts, clamped to -1 V
    expected_out = max(-I.HOMING_CLAMP_COUNTS, -I.HOMING_GAIN * 400 - I.HOMING_DEADBAND_COUNTS)
    assert _homing_cycles_in_chunks(chunk, 400, off) == (
        off + I.HOMING_CENTRED_CYCLES, [expected_out] * off + [0] * I.HOMING_CENTRED_CYCLES)


def test_homing_is_played_cycle_by_cycle_unless_the_caller_says_the_inputs_hold():
    """The default of cycles_available is the safe one: the homing output follows the position, so a
    caller that does not say the position holds gets one cycle, however many it asks for."""
    b = Bench()
    b.start()
    b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)
    assert b.prog.state == State.HOMING
    assert b.prog.cycles_available(50) == 1
    assert b.prog.cycles_available(50, inputs_constant=True) > 1  # the same cycle, with the position held
