"""Every PLC state x every safety event, against the emulator over S7 (issue 17).

The table EXPECTED is the specification the SCL follows (docs/plc-interface.md, "State x event
matrix"). Each cell brings the emulated CPU into the state, applies the event, and asserts the
resulting state and fault, and that both outputs are 0 within the cycle budget: from the second
cycle after the one that read the event (e-stop, STOP, RESET, end stop), within 800 ms of the last
heartbeat (watchdog), and in every cycle after OB100 (CPU STOP and restart). One emulator at real
time serves every cell; a cell takes about 0.1 s (a watchdog or VERIFY cell up to ~1.5 s).
"""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from rig.model import command_table
from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusFlags
from rig.sim.testing import rig_session, wait_until
from tests.integration.test_emulator import Raw

TABLE = command_table(0.5, 5).counts  # 2000 samples: a VERIFY is slow enough to catch busy
STATES = ["IDLE", "HOMING", "RUNNING", "DONE", "FAULT", "VERIFY"]
EVENTS = ["estop", "watchdog", "cpu_restart", "end_stop", "stop", "reset", "estop_chain"]
MOVING = (State.HOMING, State.RUNNING)
VERIFY_WORDS_PER_CYCLE = 2  # a VERIFY of 2000 samples is busy for 1000 cycles (1 s)

F = Fault
S = State
# (state, event): (state after, fault after, CommandResult of the event's command or None,
#                  for the VERIFY row: does the VERIFY still get its OK acknowledgement?)
EXPECTED = {
    ("IDLE", "estop"): (S.FAULT, F.ESTOP, None, None),
    ("IDLE", "watchdog"): (S.IDLE, F.NONE, None, None),
    ("IDLE", "cpu_restart"): (S.IDLE, F.NONE, None, None),
    ("IDLE", "end_stop"): (S.IDLE, F.NONE, None, None),
    ("IDLE", "stop"): (S.IDLE, F.NONE, CommandResult.OK, None),
    ("IDLE", "reset"): (S.IDLE, F.NONE, CommandResult.OK, None),
    ("HOMING", "estop"): (S.FAULT, F.ESTOP, None, None),
    ("HOMING", "watchdog"): (S.FAULT, F.WATCHDOG, None, None),
    ("HOMING", "cpu_restart"): (S.FAULT, F.CPU_RESTART, None, None),
    ("HOMING", "end_stop"): (S.FAULT, F.END_STOP, None, None),
    ("HOMING", "stop"): (S.IDLE, F.NONE, CommandResult.OK, None),
    ("HOMING", "reset"): (S.HOMING, F.NONE, CommandResult.BAD_STATE, None),
    ("RUNNING", "estop"): (S.FAULT, F.ESTOP, None, None),
    ("RUNNING", "watchdog"): (S.FAULT, F.WATCHDOG, None, None),
    ("RUNNING", "cpu_restart"): (S.FAULT, F.CPU_RESTART, None, None),
    ("RUNNING", "end_stop"): (S.FAULT, F.END_STOP, None, None),
    ("RUNNING", "stop"): (S.IDLE, F.NONE, CommandResult.OK, None),
    ("RUNNING", "reset"): (S.RUNNING, F.NONE, CommandResult.BAD_STATE, None),
    ("DONE", "estop"): (S.FAULT, F.ESTOP, None, None),
    ("DONE", "watchdog"): (S.DONE, F.NONE, None, None),
    ("DONE", "cpu_restart"): (S.DONE, F.NONE, None, None),
    ("DONE", "end_stop"): (S.DONE, F.NONE, None, None),
    ("DONE", "stop"): (S.DONE, F.NONE, CommandResult.OK, None),
    ("DONE", "reset"): (S.IDLE, F.NONE, CommandResult.OK, None),
    # FAULT here is an end-stop fault; the first fault since the last reset is kept
    ("FAULT", "estop"): (S.FAULT, F.END_STOP, None, None),
    ("FAULT", "watchdog"): (S.FAULT, F.END_STOP, None, None),
    ("FAULT", "cpu_restart"): (S.FAULT, F.END_STOP, None, None),
    ("FAULT", "end_stop"): (S.FAULT, F.END_STOP, None, None),
    ("FAULT", "stop"): (S.FAULT, F.END_STOP, CommandResult.OK, None),
    ("FAULT", "reset"): (S.IDLE, F.NONE, CommandResult.OK, None),
    # VERIFY busy, from IDLE: the checksum engine drives nothing; a CPU restart, STOP and RESET drop it
    ("VERIFY", "estop"): (S.FAULT, F.ESTOP, None, True),
    # the hardwired e-stop chain opens (issue 26): a fault in every state, the first fault kept
    ("IDLE", "estop_chain"): (S.FAULT, F.ESTOP_CHAIN, None, None),
    ("HOMING", "estop_chain"): (S.FAULT, F.ESTOP_CHAIN, None, None),
    ("RUNNING", "estop_chain"): (S.FAULT, F.ESTOP_CHAIN, None, None),
    ("DONE", "estop_chain"): (S.FAULT, F.ESTOP_CHAIN, None, None),
    ("FAULT", "estop_chain"): (S.FAULT, F.END_STOP, None, None),
    ("VERIFY", "estop_chain"): (S.FAULT, F.ESTOP_CHAIN, None, True),
    ("VERIFY", "watchdog"): (S.IDLE, F.NONE, None, True),
    ("VERIFY", "cpu_restart"): (S.IDLE, F.NONE, None, False),
    ("VERIFY", "end_stop"): (S.IDLE, F.NONE, None, True),
    ("VERIFY", "stop"): (S.IDLE, F.NONE, CommandResult.OK, False),  # STOP and RESET drop a busy VERIFY (issue 26)
    ("VERIFY", "reset"): (S.IDLE, F.NONE, CommandResult.OK, False),
}
assert set(EXPECTED) == {(s, e) for s in STATES for e in EVENTS}


class Rig:
    def __init__(self, emu, cli, raw):
        self.emu, self.cli, self.raw = emu, cli, raw

    def status(self) -> I.StatusBlock:
        return self.raw.status()

    def send(self, bits: Command) -> int:
        """Issue a command on the raw connection, without waiting (the PLC's own CommandSeq is the base)."""
        seq = I.next_seq(struct.unpack(">h", self.raw.c.db_read(I.DB_CONTROL, I.CTL_COMMAND_SEQ, 2))[0])
        self.raw.w(I.DB_CONTROL, I.CTL_COMMAND, ">h", int(bits))
        self.raw.w(I.DB_CONTROL, I.CTL_COMMAND_SEQ, ">h", seq)
        return seq

    def wait(self, pred, timeout=3.0, what="condition"):
        return wait_until(lambda: (s := self.status()) and pred(s) and s, timeout, what=what)

    def last_write_cycle(self, start: int) -> int:
        return [w for w in self.emu.control_writes() if w.start == start][-1].cycle

    def recover(self):
        emu, cli = self.emu, self.cli
        emu.end_stop_open = False
        emu.estop_chain_open = False
        if emu.cpu_mode != "RUN":
            emu.set_cpu_mode("RUN")
        cli.resume_heartbeat()
        emu.program.homing_cycles = I.HOMING_MIN_CYCLES
        self.wait(lambda s: not s.flags & StatusFlags.VERIFY_BUSY, 5.0, "VERIFY finished")
        emu.program.engine.words_per_cycle = I.EMULATED_CHECKSUM_WORDS_PER_CYCLE
        self.raw.w(I.DB_CONTROL, I.CTL_ESTOP, ">h", 0)
        if self.status().state in MOVING:
            seq = self.send(Command.STOP)
            self.wait(lambda s: s.command_ack == seq, what="STOP ack")
        seq = self.send(Command.RESET)
        self.wait(lambda s: s.command_ack == seq and s.state == State.IDLE, what="RESET to IDLE")
        self.wait(lambda s: s.flags & StatusFlags.HEARTBEAT_OK, what="heartbeat OK")


@pytest.fixture(scope="module")
def shared_rig():
    with rig_session(time_scale=1.0) as (emu, cli):
        raw = Raw(emu.port)
        cli.upload_tables(TABLE)
        try:
            yield Rig(emu, cli, raw)
        finally:
            raw.close()


@pytest.fixture
def rig(shared_rig):
    shared_rig.recover()
    yield shared_rig
    shared_rig.recover()


def enter(rig: Rig, state: str):
    """Bring the PLC into ``state``; for VERIFY return the VERIFY's sequence number."""
    emu, cli = rig.emu, rig.cli
    if state == "IDLE":
        return None
    if state == "HOMING":
        emu.program.homing_cycles = 20000  # latched at START: homing lasts 20 s unless the event ends it
        cli.start_run("single", 60000)
        rig.wait(lambda s: s.state == State.HOMING, what="HOMING")
    elif state == "RUNNING":
        cli.start_run("single", 60000)
        rig.wait(lambda s: s.state == State.RUNNING and s.sample_index > 20, what="RUNNING")
        wait_until(lambda: emu.outputs != (0, 0), 1.0, what="outputs live")
    elif state == "DONE":
        cli.start_run("single", 10)
        rig.wait(lambda s: s.state == State.DONE, what="DONE")
    elif state == "FAULT":
        cli.start_run("single", 60000)
        rig.wait(lambda s: s.state == State.HOMING, what="HOMING")
        emu.end_stop_open = True
        rig.wait(lambda s: s.state == State.FAULT and s.fault == Fault.END_STOP, what="FAULT/end stop")
        emu.end_stop_open = False
    elif state == "VERIFY":
        emu.program.engine.words_per_cycle = VERIFY_WORDS_PER_CYCLE
        seq = rig.send(Command.VERIFY)
        rig.wait(lambda s: s.flags & StatusFlags.VERIFY_BUSY, what="VERIFY busy")
        return seq
    return None


def apply(rig: Rig, event: str):
    """Apply ``event``; return (first cycle from which the outputs must be 0, the event command's seq)."""
    emu, cli = rig.emu, rig.cli
    if event == "estop":  # the e-stop word, as the client writes it (its latency is tests/integration/test_plc_client.py's)
        rig.raw.w(I.DB_CONTROL, I.CTL_ESTOP, ">h", 1)
        rig.wait(lambda s: s.estop_active, what="e-stop seen")
        return rig.last_write_cycle(I.CTL_ESTOP) + 2, None
    if event == "watchdog":
        cli.stop_heartbeat()
        rig.wait(lambda s: not s.flags & StatusFlags.HEARTBEAT_OK, 2.0, "heartbeat lost")
        return rig.last_write_cycle(I.CTL_HEARTBEAT) + 800, None
    if event == "cpu_restart":
        emu.set_cpu_mode("STOP")
        wait_until(lambda: emu.outputs == (0, 0), 0.1, what="outputs disabled in STOP")
        time.sleep(0.03)
        stopped = emu.cycle_count
        emu.set_cpu_mode("RUN")
        wait_until(lambda: emu.cycle_count > stopped + 2, 2.0, what="cycles after the restart")
        return stopped, None
    if event == "end_stop":
        emu.end_stop_open = True
        emu.wait_cycles(5)
        return emu.end_stop_changed_cycle + 2, None
    if event == "estop_chain":
        emu.estop_chain_open = True
        rig.wait(lambda s: s.chain_open and not s.enable, what="chain open seen, enable off")
        assert not emu.enable
        return emu.chain_changed_cycle + 2, None
    bits = {"stop": Command.STOP, "reset": Command.RESET}[event]
    seq = rig.send(bits)
    rig.wait(lambda s: s.command_ack == seq, what=f"{event} ack")
    return rig.last_write_cycle(I.CTL_COMMAND_SEQ) + 2, seq


@pytest.mark.parametrize("event", EVENTS)
@pytest.mark.parametrize("state", STATES)
def test_state_x_event(rig, state, event):
    want_state, want_fault, want_result, verify_acked = EXPECTED[(state, event)]
    verify_seq = enter(rig, state)
    zero_from, seq = apply(rig, event)
    st = rig.status()
    assert (st.state, st.fault) == (want_state, want_fault), f"{state} x {event}"
    if want_result is not None:
        assert st.command_ack == seq and st.command_result == want_result
    if event == "estop":
        assert st.estop_active
    if event == "watchdog":  # the watchdog trips only where the outputs may be non-zero
        assert st.watchdog_tripped == (want_fault == Fault.WATCHDOG) and not st.flags & StatusFlags.HEARTBEAT_OK
    if want_state in MOVING:  # RESET is refused while moving: the run goes on
        rig.emu.wait_cycles(5)
        assert rig.status().state == want_state
    else:
        wait_until(lambda: rig.emu.cycle_count >= zero_from + 5, 2.0, what="cycles past the budget")
        cyc, u1, u2 = rig.emu.output_trace(zero_from)
        assert cyc.size > 0 and not np.any(u1) and not np.any(u2), f"{state} x {event}: outputs live after the budget"
        assert rig.emu.outputs == (0, 0) and rig.status().outputs_zero
    if verify_seq is not None:
        if verify_acked:
            done = rig.wait(lambda s: s.command_ack == verify_seq, 3.0, "VERIFY acknowledged")
            assert done.command_result == CommandResult.OK and done.checksum_length == TABLE.size
            assert done.checksum1 == done.checksum2 == I.table_checksum(TABLE)
        else:
            assert not st.flags & StatusFlags.VERIFY_BUSY  # OB100 dropped it at once ...
            time.sleep(1.2)  # ... and it is never acknowledged, not even when the engine's late result lands
            assert rig.status().command_ack != verify_seq
