"""Issue 26: the PLC program's safety gaps, each pinned on the twin (rig/sim/program.py) cycle by cycle,
and, where the SCL's text alone can show it, on rig/plc/s7/ehes_rig.scl itself.

Each test fails on the program before issue 26 (version 2).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusFlags
from rig.sim.program import Control, Inputs, PlcProgram
from tests.unit.test_plc_program import Bench

SCL = (Path(__file__).resolve().parents[2] / "rig" / "plc" / "s7" / "ehes_rig.scl").read_text()


def _block(name: str) -> str:
    return re.search(rf"ORGANIZATION_BLOCK {name}\b.*?END_ORGANIZATION_BLOCK", SCL, re.S).group(0)


def _played(b: Bench, n: int) -> list[int]:
    """Valve 1's counts over the next n cycles as the twin's step 6 gives them (the PLC's copy, LIMITed)."""
    out = []
    for _ in range(n):
        b.prog.begin_cycle(b.ctrl, b.tick, b._tables, b.inputs)
        u1, u2 = b.prog.run_outputs(1)
        b.prog.end_cycles(1, int(u1[0]), int(u2[0]), b._tables)
        out.append(int(u1[0]))
        b.tick += 1
        b.n += 1
        if b.n % 100 == 0:
            b.beat()
    return out


class TableBench(Bench):
    """A Bench whose DB101 the test can rewrite while the program runs."""

    def __init__(self, table, **kw):
        super().__init__(**kw)
        self.db101 = np.asarray(table, np.int16).astype(">i2").tobytes()
        self.set(table_length=len(table), expected_checksum=I.table_checksum(table), run_samples=10**6)
        self.tables = self._tables

    def _tables(self, length):
        return self.db101[: 2 * length], self.db101[: 2 * length]


# ---------------------------------------------------------------- the trigger (Q4.0) and Q4.1
def test_ob35_keeps_q4_0_while_it_raises_q4_1():
    """`PQB4 := B#16#02` at the start of OB35 cleared the trigger every cycle: ten pulses, not one."""
    ob35 = _block("OB35")
    writes = re.findall(r"PQB4 := (\w+);", ob35)
    assert writes == ["qb", "qb"]
    first, last = re.findall(r"qb := ([^;]+);", ob35)
    assert first.strip() == "DB110.QByte OR B#16#02"  # Q4.0 and Q4.2 as the last cycle left them, Q4.1 set
    assert last.strip() == "DB110.QByte"


def test_the_trigger_has_one_rising_edge_on_q4_0_across_ob35_passes():
    b = Bench()
    b.set(run_samples=50)
    b.start()
    q4 = []  # Q4 as a scope sees it: during each OB35 pass (bit 1 set), then after it
    for _ in range(300):
        q4.append(b.prog.q4 | 0x02)
        b.cycle()
        q4.append(b.prog.q4)
    q40 = [v & 1 for v in q4]
    rises = sum(1 for a, c in zip(q40, q40[1:]) if c and not a)
    assert rises == 1 and sum(q40) == 2 * I.TRIGGER_CYCLES  # one pulse, 10 OB35 cycles (10 ms) high


# ---------------------------------------------------------------- Overruns wraps, and is compared
def test_ob80_wraps_the_overrun_count_instead_of_saturating():
    ob80 = _block("OB80")
    assert "DB103.Overruns := 0" in ob80 and "< 32767 THEN" not in ob80


def test_an_overrun_after_32767_of_them_still_faults_the_run():
    b = Bench()
    b.inputs = Inputs(overruns=32767)
    b.start()
    b.cycle(5)
    b.inputs = Inputs(overruns=0)  # OB80's 32768th call: the count wraps
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.OVERRUN


def test_the_emulators_ob80_wraps_too():
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(noise=False)
    emu.overruns = 32767
    emu.inject_overrun()
    assert emu.overruns == 0 and emu.inputs().overruns == 0


# ---------------------------------------------------------------- a busy VERIFY: STOP, RESET, timeout
def _busy_verify(words=1):
    b = Bench(checksum_words_per_cycle=words)
    b.cycle(2)
    b.set(table_length=4)
    vseq = b.command(Command.VERIFY)
    b.cycle()
    assert b.prog.verify_busy
    return b, vseq


@pytest.mark.parametrize("bits", [Command.STOP, Command.RESET])
def test_stop_and_reset_drop_a_busy_verify_so_start_is_accepted(bits):
    b, vseq = _busy_verify()
    b.prog.engine.run = lambda cycles, tables: None  # OB1 starved (e.g. the DB was reloaded under it)
    seq = b.command(bits)
    b.cycle()
    assert not b.prog.verify_busy and b.prog.command_ack == seq and b.prog.command_result == CommandResult.OK
    assert not b.prog.status_block().flags & StatusFlags.VERIFY_BUSY
    start = b.command(Command.START)
    b.cycle()
    assert b.prog.command_ack == start and b.prog.command_result == CommandResult.OK
    assert b.prog.state == State.HOMING
    b.cycle(20)
    assert b.prog.command_ack == start  # the dropped VERIFY is never acknowledged late


def test_a_verify_that_is_never_published_times_out():
    b, vseq = _busy_verify()
    b.prog.engine.run = lambda cycles, tables: None
    b.cycle(I.VERIFY_MAX_CYCLES - 1)
    assert b.prog.verify_busy
    b.cycle()
    assert not b.prog.verify_busy
    assert b.prog.command_ack == vseq and b.prog.command_result == CommandResult.VERIFY_TIMEOUT


# ---------------------------------------------------------------- end stops while homing
def test_homing_from_one_end_stop_does_not_excuse_the_other():
    """A stuck transducer reading the + end: homing drives towards -, the piston crosses the stroke."""
    b = Bench()
    b.inputs = Inputs.on_end_stop(25000)
    b.start()
    b.cycle(10)
    b.inputs = Inputs(position=25000, end_stop1_ok=False, end_stop2_ok=False)  # the far switch opens too
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP and b.outputs[-1][0] == 0


def test_the_start_side_switch_is_excused_only_until_it_has_closed_once():
    b = Bench()
    b.inputs = Inputs.on_end_stop(25000)
    b.start()
    b.cycle(10)
    b.inputs = Inputs(position=24900)  # the switch released
    b.cycle(3)
    assert b.prog.state == State.HOMING
    b.inputs = Inputs.on_end_stop(24950)  # and open again, still inside where it started
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP


def test_homing_that_does_not_leave_its_end_stop_in_time_faults():
    b = Bench()
    b.inputs = Inputs.on_end_stop(25000)
    b.jitter = True  # a live transducer, but the piston does not come off the switch
    b.start()
    b.cycle(I.HOMING_LEAVE_MAX_CYCLES - 1)
    assert b.prog.state == State.HOMING
    b.cycle(2)
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP


def test_homing_that_leaves_its_end_stop_in_time_goes_on():
    b = Bench()
    b.inputs = Inputs.on_end_stop(25000)
    b.start()
    b.cycle(10)
    b.inputs = Inputs(position=25000 - I.HOMING_TOL_COUNTS)  # off the switch and 0.5 mm in
    b.jitter = True
    b.cycle(I.HOMING_LEAVE_MAX_CYCLES)
    assert b.prog.state == State.HOMING and b.prog.fault == Fault.NONE


# ---------------------------------------------------------------- the tables: LIMITed, and the PLC's copy
def test_table_values_beyond_10_v_are_limited_to_27648():
    table = [32000, -32000, 27649, -27649, 27648, 100]
    b = TableBench(table)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 500)
    # (until() returns after the first RUNNING cycle, which played sample 0)
    assert _played(b, 6) == [-27648, 27648, -27648, 27648, 100, 27648]
    assert re.findall(r"LIMIT\(MN := -MAX_COUNTS, IN := DB104\.Table([12])\[i\], MX := MAX_COUNTS\)", SCL) == ["1", "2"]


def test_a_table_written_after_the_homing_copy_is_not_played():
    table = np.arange(1, 65, dtype=np.int16) * 100
    b = TableBench(table)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 500)
    b.db101 = (table * 0 + 9999).astype(">i2").tobytes()  # the host (or anyone) rewrites DB101 while running
    played = _played(b, 128)
    assert played == list(table[1:]) + list(table) + [table[0]]  # the checked copy plays on (sample 0 was played)


def test_the_homing_checksum_is_of_the_copy_and_a_change_before_it_faults():
    table = np.arange(1, 65, dtype=np.int16) * 100
    b = TableBench(table, checksum_words_per_cycle=8)
    b.start()
    b.cycle(2)  # the copy has got 16 words so far; DB101 changes behind it
    b.db101 = (table + 1).astype(">i2").tobytes()
    b.until(lambda p: p.state != State.HOMING, 500)
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.CHECKSUM
    fb101 = re.search(r"FUNCTION_BLOCK FB101\b.*?END_FUNCTION_BLOCK", SCL, re.S).group(0)
    assert "DB104.Table1[Idx] := w; w := DB104.Table1[Idx];" in fb101  # the sum is taken of the copy


# ---------------------------------------------------------------- a frozen position, OB82
def test_a_frozen_position_while_driven_faults_homing():
    b = Bench()
    b.inputs = Inputs(position=3000)  # a broken wire that reads a constant, or a stuck transducer
    b.start()
    b.cycle(I.FROZEN_CYCLES - 1)
    assert b.prog.state == State.HOMING
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.POSITION_FROZEN and b.outputs[-1][0] == 0


def test_a_frozen_position_is_no_fault_while_nothing_drives_the_valves():
    b = Bench()
    b.set(run_samples=10**5)
    b.start()  # centred at 0: the homing output is 0
    b.until(lambda p: p.state == State.RUNNING, 500)
    b.cycle(3 * I.FROZEN_CYCLES)  # Bench's table is +-1000 counts (0.36 V): never driven at 1 V
    assert b.prog.state == State.RUNNING


def test_a_frozen_position_while_running_at_full_drive_faults():
    table = np.full(8, 20000, np.int16)
    b = TableBench(table)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 500)
    _played(b, I.FROZEN_CYCLES + 2)
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.POSITION_FROZEN


def test_a_diagnostic_interrupt_faults_a_run_and_is_only_counted_when_idle():
    b = Bench()
    b.inputs = Inputs(diag_events=1)
    b.cycle(3)
    assert b.prog.state == State.IDLE
    b.start()
    b.cycle(3)
    b.inputs = Inputs(diag_events=2)
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.DIAGNOSTIC
    assert "DB103.DiagEvents" in _block("OB82")


# ---------------------------------------------------------------- the hardwired e-stop chain, the enable
def test_an_open_chain_faults_at_once_and_no_command_clears_it_while_open():
    b = Bench()
    b.start()
    b.cycle(3)
    assert b.prog.enable and b.prog.status_block().flags & StatusFlags.ENABLE
    b.inputs = Inputs(chain_ok=False)
    b.cycle()
    st = b.prog.status_block()
    assert st.state == State.FAULT and st.fault == Fault.ESTOP_CHAIN and st.chain_open and not st.enable
    assert b.outputs[-1][0] == 0 and b.prog.q4 & 0x04 == 0
    for bits, result in ((Command.RESET, CommandResult.CHAIN_OPEN), (Command.START, CommandResult.CHAIN_OPEN)):
        seq = b.command(bits)
        b.cycle()
        assert b.prog.command_ack == seq and b.prog.command_result == result and b.prog.state == State.FAULT
    b.inputs = Inputs()
    b.cycle()
    assert b.prog.state == State.FAULT and not b.prog.chain_open  # closed again: still latched
    b.command(Command.RESET)
    b.cycle()
    assert b.prog.state == State.IDLE and b.prog.fault == Fault.NONE


def test_an_open_chain_in_idle_is_a_fault_too():
    b = Bench()
    b.inputs = Inputs(chain_ok=False)
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.ESTOP_CHAIN


def test_the_enable_is_on_only_in_homing_and_running():
    b = Bench()
    b.set(run_samples=20)
    seen = {}
    b.cycle(2)
    seen[b.prog.state] = {b.prog.enable}
    b.command(Command.START)
    for _ in range(200):
        b.cycle()
        seen.setdefault(b.prog.state, set()).add(b.prog.enable)
    assert seen == {State.IDLE: {False}, State.HOMING: {True}, State.RUNNING: {True}, State.DONE: {False}}
    fb100 = re.search(r"FUNCTION_BLOCK FB100\b.*?END_FUNCTION_BLOCK", SCL, re.S).group(0)
    assert "Enable := ChainOk AND (State = S_HOMING OR State = S_RUNNING);" in fb100


def test_the_chain_and_the_enable_are_read_and_written_where_the_interface_says():
    ob35 = _block("OB35")
    assert "ChainOk := (di AND B#16#04) = B#16#04" in ob35  # I0.2
    fb100 = re.search(r"FUNCTION_BLOCK FB100\b.*?END_FUNCTION_BLOCK", SCL, re.S).group(0)
    assert "IF Enable THEN QByte := QByte OR B#16#04; END_IF;" in fb100  # Q4.2
    raw = bytearray(I.encode_status(PlcProgram().status_block()))
    raw[I.ST_FLAGS + 1] = int(StatusFlags.CHAIN_OPEN | StatusFlags.ENABLE)
    st = I.decode_status(bytes(raw))
    assert st.chain_open and st.enable  # decoded, not masked away


def test_the_interface_version_is_3_everywhere():
    assert I.PROGRAM_VERSION == 3
    assert "PROGRAM_VERSION := 3;" in SCL and "ProgramVersion := 3;" in SCL
    assert PlcProgram().status_block().program_version == 3


def test_the_4_20_ma_reading_is_centred_and_its_codes_pass_through():
    ob35 = _block("OB35")
    assert "INT_TO_DINT(raw) * 2 - 27648" in ob35
    assert "IF INT_TO_WORD(raw) = W#16#7FFF OR INT_TO_WORD(raw) = W#16#8000 THEN" in ob35


def test_control_and_inputs_still_decode():  # the twin's Control layout did not move
    assert Control.decode(bytes(I.CONTROL_SIZE)).command == 0
    assert dataclasses.replace(Inputs(), chain_ok=False).end_stop_ok
