"""The emulated PLC program (rig/sim/program.py) as pure logic, cycle by cycle, no sockets.

Fast checks of the rules of docs/plc-interface.md that the tests over S7 reach only slowly or
not at all (the exact cycle a phase ends, what a warm restart keeps, which events the emulator
is told). They make the mutation run of rig.sim.program meaningful (docs/reliability.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusFlags
from rig.sim.program import RUN_ABORTED, RUN_DONE, RUN_STARTED, Control, PlcProgram

N = 100  # table samples: VERIFY takes ceil(100 / 32) = 4 cycles
TABLE = (np.arange(N) * 50 - 2500).astype(np.int16)
RAW = TABLE.astype(">i2").tobytes()
CS = I.table_checksum(TABLE)
DT = I.CYCLE_S


def tables(length):
    return RAW[: 2 * length], RAW[: 2 * length]


class Rig:
    """Drives a PlcProgram the way the emulator does: a control word, a clock and the tables."""

    def __init__(self, homing_cycles: int = 5):
        self.p = PlcProgram(homing_cycles=homing_cycles)
        self.now = 100.0
        self.seq = 0
        self.ctrl = dict(command=0, command_seq=0, estop=0, heartbeat=1, valve_mask=3,
                         table_length=N, run_samples=20, expected_checksum=CS)
        self.events: list[str] = []
        assert self.p.startup(Control(**self.ctrl), self.now) == []  # OB100, as the emulator runs it first
        self.cycle()
        assert not self.p.heartbeat_ok  # the value at start-up is not a live heartbeat ...
        self.beat()
        self.cycle()  # ... a change is
        assert self.p.heartbeat_ok

    def cycle(self, n: int = 1, out: int = 7) -> int:
        ev = self.p.begin_cycle(Control(**self.ctrl), self.now, tables)
        self.events += ev
        k = self.p.cycles_available(n)
        self.p.end_cycles(k, out if self.p.state == State.RUNNING else 0, out if self.p.state == State.RUNNING else 0)
        self.now += k * DT
        return k

    def beat(self) -> None:
        self.ctrl["heartbeat"] += 1

    def command(self, bits, **fields) -> None:
        self.seq = I.next_seq(self.seq)
        self.ctrl.update(fields, command=int(bits), command_seq=self.seq)
        self.cycle()

    def start(self) -> None:
        self.command(Command.START)
        assert self.p.state == State.HOMING and self.p.command_result == CommandResult.OK

    def run_to(self, state: State, limit: int = 1000) -> int:
        cycles = 0
        while self.p.state != state:
            self.beat()
            cycles += self.cycle()
            assert cycles < limit, f"never reached {state.name}; at {self.p.state.name}"
        return cycles


def test_raise_fault_aborts_only_a_moving_program():
    r = Rig()
    assert r.p.raise_fault(Fault.END_STOP) == []  # nothing was moving
    assert r.p.state == State.FAULT and r.p.fault == Fault.END_STOP
    r.command(Command.RESET)
    r.start()
    assert r.p.raise_fault(Fault.END_STOP) == [RUN_ABORTED]
    r2 = Rig()
    r2.start()
    r2.run_to(State.RUNNING)
    r2.p.out1 = r2.p.out2 = 5
    assert r2.p.raise_fault(Fault.INTERNAL) == [RUN_ABORTED]
    assert (r2.p.out1, r2.p.out2) == (0, 0) and r2.p.fault == Fault.INTERNAL
    assert r2.p.raise_fault(Fault.END_STOP) == [] and r2.p.fault == Fault.INTERNAL  # the first fault is kept


def test_a_run_homes_then_plays_exactly_run_samples_then_is_done():
    r = Rig(homing_cycles=5)
    r.start()
    assert r.events == []
    # the START cycle and 4 more home (5 = max(homing_cycles, ceil(100 / 32) = 4)); the cycle that
    # ends homing plays sample 0: run_to counts 4 + 1
    homing = r.run_to(State.RUNNING)
    assert homing == 5
    assert r.events == [RUN_STARTED] and r.p.sample_index == 1
    assert r.p.checksum1 == r.p.checksum2 == CS and r.p.checksum_length == N
    chunks = []
    while r.p.state == State.RUNNING:
        r.beat()
        chunks.append(r.cycle(n=3))
    assert chunks == [3] * 6 + [1, 3]  # 19 more samples in chunks cut at the run's end, then DONE
    assert r.p.sample_index == 20
    assert r.p.state == State.DONE and r.events == [RUN_STARTED, RUN_DONE]
    assert r.p.run_id == 1 and r.p.run_samples == 20 and r.p.valve_mask == 3 and r.p.table_length == N


def test_homing_lasts_as_long_as_the_checksum_of_a_long_table():
    r = Rig(homing_cycles=1)
    r.start()
    assert r.run_to(State.RUNNING) == math.ceil(N / I.CHECKSUM_WORDS_PER_CYCLE)


def test_cycles_available_stops_at_every_phase_end():
    r = Rig(homing_cycles=5)
    assert r.p.cycles_available(50) == 50  # idle: nothing to decide
    assert r.p.cycles_available(0) == 1
    r.start()
    assert r.p.cycles_available(50) == 4  # one homing cycle already played
    r.run_to(State.RUNNING)
    assert r.p.cycles_available(50) == 19  # sample 0 was played in the cycle that ended homing
    assert r.p.cycles_available(7) == 7


def test_wrong_checksum_at_the_end_of_homing_faults_without_playing():
    r = Rig()
    r.ctrl["expected_checksum"] = CS ^ 1
    r.start()
    r.run_to(State.FAULT)
    assert r.p.fault == Fault.CHECKSUM and r.events == [RUN_ABORTED] and r.p.sample_index == 0


def test_watchdog_trips_only_while_homing_or_running():
    r = Rig()
    r.now += 2 * I.WATCHDOG_TIMEOUT_S  # no beat for a second, idle: no fault
    r.cycle()
    assert r.p.state == State.IDLE and not r.p.heartbeat_ok and not r.p.watchdog_tripped
    r.beat()
    r.cycle()
    assert r.p.heartbeat_ok
    r.start()
    r.run_to(State.RUNNING)
    r.now += I.WATCHDOG_TIMEOUT_S - 0.01  # just within the limit: still running
    r.cycle()
    assert r.p.state == State.RUNNING and r.p.heartbeat_ok
    r.now += 0.02
    r.cycle()
    assert r.p.state == State.FAULT and r.p.fault == Fault.WATCHDOG and r.p.watchdog_tripped
    assert r.events[-1] == RUN_ABORTED
    st = r.p.status_block()
    assert st.flags & StatusFlags.WATCHDOG_TRIPPED and not st.flags & StatusFlags.HEARTBEAT_OK


def test_estop_is_a_level_that_faults_at_once_and_blocks_reset():
    r = Rig()
    r.start()
    r.ctrl["estop"] = 1
    r.cycle()
    assert r.p.state == State.FAULT and r.p.fault == Fault.ESTOP and r.p.estop_active
    assert r.events == [RUN_ABORTED]
    assert r.p.status_block().flags & StatusFlags.ESTOP_ACTIVE
    r.command(Command.RESET)
    assert r.p.command_result == CommandResult.ESTOP_ACTIVE and r.p.state == State.FAULT
    r.ctrl["estop"] = 0
    r.cycle()
    assert not r.p.estop_active and r.p.state == State.FAULT  # released, still latched
    r.command(Command.RESET)
    assert r.p.command_result == CommandResult.OK and r.p.state == State.IDLE and r.p.fault == Fault.NONE


def test_the_estop_bit_of_the_command_word_counts_too():
    r = Rig()
    r.ctrl["command"] = int(Command.ESTOP)
    r.cycle()
    assert r.p.state == State.FAULT and r.p.fault == Fault.ESTOP


def test_reset_clears_the_watchdog_flag_but_not_while_moving():
    r = Rig()
    r.start()
    r.command(Command.RESET)
    assert r.p.command_result == CommandResult.BAD_STATE and r.p.state == State.HOMING
    r.now += 1.0
    r.cycle()
    assert r.p.watchdog_tripped
    r.beat()
    r.command(Command.RESET)
    assert r.p.state == State.IDLE and not r.p.watchdog_tripped and r.p.fault == Fault.NONE


def test_stop_ends_a_run_and_is_harmless_when_idle():
    r = Rig()
    r.command(Command.STOP)
    assert r.p.command_result == CommandResult.OK and r.p.state == State.IDLE and r.events == []
    r.start()
    r.run_to(State.RUNNING)
    r.command(Command.STOP)
    assert r.p.state == State.IDLE and r.events == [RUN_STARTED, RUN_ABORTED]


def test_a_command_is_executed_once_per_new_sequence_number():
    r = Rig()
    r.start()
    r.command(Command.STOP)
    run_id = r.p.run_id
    for _ in range(3):  # the START word stays, the sequence number does not change: nothing happens
        r.ctrl["command"] = int(Command.START)
        r.beat()
        r.cycle()
    assert r.p.state == State.IDLE and r.p.run_id == run_id
    assert r.p.command_ack == r.seq


@pytest.mark.parametrize("bits", [0, int(Command.START | Command.RESET), int(Command.VERIFY | Command.STOP)])
def test_zero_or_several_command_bits_are_refused(bits):
    r = Rig()
    r.command(bits)
    assert r.p.command_result == CommandResult.BAD_COMMAND and r.p.state == State.IDLE


def test_verify_publishes_the_checksums_after_the_table_is_summed():
    r = Rig()
    r.command(Command.VERIFY)
    busy = 0
    while r.p.command_ack != r.seq:
        assert r.p.status_block().flags & StatusFlags.VERIFY_BUSY and r.p.busy
        r.cycle()
        busy += 1
        assert busy < 10
    assert r.p.command_result == CommandResult.OK and not r.p.busy
    assert r.p.checksum1 == r.p.checksum2 == CS and r.p.checksum_length == N
    assert busy == math.ceil(N / I.CHECKSUM_WORDS_PER_CYCLE)  # the VERIFY cycle + 3 more sum, the 4th publishes


def test_verify_and_start_are_refused_while_verifying():
    r = Rig()
    r.command(Command.VERIFY)
    verify_seq = r.seq
    r.command(Command.START)
    assert r.p.command_ack == r.seq and r.p.command_result == CommandResult.BAD_STATE
    r.command(Command.VERIFY)
    assert r.p.command_result == CommandResult.BAD_STATE
    r.run_to(State.IDLE)
    while r.p.busy:
        r.cycle()
    assert r.p.command_ack == verify_seq and r.p.command_result == CommandResult.OK


def test_verify_is_refused_while_moving_and_for_a_bad_length():
    r = Rig()
    r.command(Command.VERIFY, table_length=0)
    assert r.p.command_result == CommandResult.BAD_TABLE_LENGTH and not r.p.busy
    r.command(Command.VERIFY, table_length=I.WAVEFORM_SIZE // 4 + 1)
    assert r.p.command_result == CommandResult.BAD_TABLE_LENGTH
    r.ctrl["table_length"] = N
    r.start()
    r.command(Command.VERIFY)
    assert r.p.command_result == CommandResult.BAD_STATE and r.p.state == State.HOMING


@pytest.mark.parametrize("field,value,result", [
    ("table_length", 0, CommandResult.BAD_TABLE_LENGTH),
    ("table_length", I.WAVEFORM_SIZE // 4 + 1, CommandResult.BAD_TABLE_LENGTH),
    ("run_samples", 0, CommandResult.BAD_RUN_SAMPLES),
    ("valve_mask", 0, CommandResult.BAD_VALVE_MASK),
    ("valve_mask", 4, CommandResult.BAD_VALVE_MASK),
    ("estop", 1, CommandResult.ESTOP_ACTIVE),
])
def test_start_refusals(field, value, result):
    r = Rig()
    r.command(Command.START, **{field: value})
    assert r.p.command_result == result and r.p.run_id == 0
    assert r.p.state in (State.IDLE, State.FAULT)


def test_start_limits_are_inclusive():
    r = Rig()
    r.command(Command.START, table_length=I.WAVEFORM_SIZE // 4, run_samples=1, valve_mask=1)
    assert r.p.command_result == CommandResult.OK and r.p.state == State.HOMING


def test_start_needs_a_heartbeat_seen_changing_recently():
    r = Rig()
    r.now += I.WATCHDOG_TIMEOUT_S + 0.01
    r.command(Command.START)
    assert r.p.command_result == CommandResult.NO_HEARTBEAT and r.p.state == State.IDLE


def test_start_is_refused_in_fault_and_while_running_but_allowed_when_done():
    r = Rig()
    r.p.raise_fault(Fault.END_STOP)
    r.command(Command.START)
    assert r.p.command_result == CommandResult.BAD_STATE
    r.command(Command.RESET)
    r.start()
    r.command(Command.START)
    assert r.p.command_result == CommandResult.BAD_STATE and r.p.run_id == 1
    r.run_to(State.DONE)
    r.start()
    assert r.p.run_id == 2


def test_run_id_wraps_like_a_dint():
    r = Rig()
    r.p.run_id = 2**31 - 1
    r.start()
    assert r.p.run_id == -(2**31)


def test_warm_restart_faults_a_moving_program_and_forgets_the_heartbeat():
    r = Rig()
    r.start()
    r.run_to(State.RUNNING)
    r.p.out1 = r.p.out2 = 9
    r.seq = I.next_seq(r.seq)
    r.ctrl.update(command=int(Command.STOP), command_seq=r.seq)  # written during STOP: not executed
    events = r.p.startup(Control(**r.ctrl), r.now)
    assert events == [RUN_ABORTED]
    assert r.p.state == State.FAULT and r.p.fault == Fault.CPU_RESTART
    assert (r.p.out1, r.p.out2) == (0, 0) and not r.p.heartbeat_ok
    assert r.p.heartbeat_seen == r.ctrl["heartbeat"]
    r.cycle()
    assert r.p.command_ack != r.seq  # the STOP written during STOP mode was not executed
    assert not r.p.heartbeat_ok  # the same heartbeat value is not a live heartbeat
    r.beat()
    r.cycle()
    assert r.p.heartbeat_ok


def test_warm_restart_when_idle_or_verifying_keeps_the_state():
    r = Rig()
    r.command(Command.VERIFY)
    assert r.p.busy
    assert r.p.startup(Control(**r.ctrl), r.now) == []
    assert r.p.state == State.IDLE and r.p.fault == Fault.NONE and not r.p.busy
    assert not r.p.status_block().flags & StatusFlags.VERIFY_BUSY


def test_status_block_reports_the_program():
    r = Rig()
    r.start()
    r.run_to(State.RUNNING)
    r.cycle(out=123)
    st = I.decode_status(I.encode_status(r.p.status_block()))
    assert st.state == State.RUNNING and st.fault == Fault.NONE
    assert (st.out1, st.out2) == (123, 123) and st.sample_index == r.p.sample_index == 2
    assert st.run_id == 1 and st.run_samples == 20 and st.valve_mask == 3 and st.table_length == N
    assert st.checksum1 == st.checksum2 == CS and st.checksum_length == N
    assert st.command_ack == r.seq and st.command_result == CommandResult.OK
    assert st.cycle_count == r.p.cycle_count and st.heartbeat_seen == r.ctrl["heartbeat"]
    assert st.flags == StatusFlags.HEARTBEAT_OK and st.cpu_mode_word == int(I.CpuMode.RUN)


def test_a_new_program_publishes_an_all_clear_status():
    """Power-on before the first cycle: IDLE, no fault, no flags, every counter and checksum 0."""
    st = PlcProgram().status_block()
    assert st.state == State.IDLE and st.fault == Fault.NONE and st.flags == StatusFlags(0)
    assert (st.cycle_count, st.run_id, st.sample_index, st.run_samples) == (0, 0, 0, 0)
    assert (st.checksum1, st.checksum2, st.checksum_length) == (0, 0, 0)
    assert (st.command_ack, st.command_result, st.out1, st.out2) == (0, CommandResult.OK, 0, 0)
    assert (st.valve_mask, st.table_length, st.heartbeat_seen) == (0, 0, 0)
