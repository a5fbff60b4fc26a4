"""The emulated PLC program (rig/sim/program.py) as pure logic, cycle by cycle, no sockets.

Fast checks of the rules of docs/plc-interface.md that the tests over S7 reach only slowly or
not at all (the exact cycle a phase ends, what a warm restart keeps, which events the emulator
is told). They make the mutation run of rig.sim.program meaningful (docs/reliability.md).

Fourteen tests of this file were written against the program before it was rewritten to follow
the SCL step by step (issue 18: the checksum job in OB1, the homing P controller); they were
removed at the merge, and tests/unit/test_plc_program.py covers those phases of the new program.
"""

from __future__ import annotations


import numpy as np
import pytest

from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusFlags
from rig.sim.program import RUN_ABORTED, Control, PlcProgram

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


def test_run_id_wraps_like_a_dint():
    r = Rig()
    r.p.run_id = 2**31 - 1
    r.start()
    assert r.p.run_id == -(2**31)


def test_warm_restart_when_idle_or_verifying_keeps_the_state():
    r = Rig()
    r.command(Command.VERIFY)
    assert r.p.busy
    assert r.p.startup(Control(**r.ctrl), r.now) == []
    assert r.p.state == State.IDLE and r.p.fault == Fault.NONE and not r.p.busy
    assert not r.p.status_block().flags & StatusFlags.VERIFY_BUSY


def test_a_new_program_publishes_an_all_clear_status():
    """Power-on before the first cycle: IDLE, no fault, no flags, every counter and checksum 0."""
    st = PlcProgram().status_block()
    assert st.state == State.IDLE and st.fault == Fault.NONE and st.flags == StatusFlags(0)
    assert (st.cycle_count, st.run_id, st.sample_index, st.run_samples) == (0, 0, 0, 0)
    assert (st.checksum1, st.checksum2, st.checksum_length) == (0, 0, 0)
    assert (st.command_ack, st.command_result, st.out1, st.out2) == (0, CommandResult.OK, 0, 0)
    assert (st.valve_mask, st.table_length, st.heartbeat_seen) == (0, 0, 0)
