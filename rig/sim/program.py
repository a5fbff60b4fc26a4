"""The PLC program's state machine, as pure logic (no sockets, no model).

This is the Python twin of ``rig/plc/s7/ehes_rig.scl`` (FB "EhesRig" in
OB35); both follow ``docs/plc-interface.md``. One call of ``begin_cycle``
is the part of an OB35 cycle that reads the control DB and decides; the
emulator then plays ``cycles_available`` cycles in which nothing can change
(outputs from the table, or 0) and calls ``end_cycles``. With n = 1 this is
exactly one OB35 cycle; larger n is the emulator's fast path.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from rig.model.table import MAX_TABLE_SAMPLES
from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusBlock, StatusFlags

_CONTROL_FMT = ">hhhhhhiI"


@dataclass(frozen=True)
class Control:
    command: int
    command_seq: int
    estop: int
    heartbeat: int
    valve_mask: int
    table_length: int
    run_samples: int
    expected_checksum: int

    @classmethod
    def decode(cls, raw: bytes) -> "Control":
        return cls(*struct.unpack_from(_CONTROL_FMT, raw, 0))

    @property
    def estop_requested(self) -> bool:
        return self.estop != 0 or bool(self.command & Command.ESTOP)


# Events the emulator acts on
RUN_STARTED = "run_started"  # first RUNNING cycle follows: centre the model, trigger the VIBXPERT
RUN_DONE = "run_done"  # the run played all its samples
RUN_ABORTED = "run_aborted"  # homing or running ended early (stop, e-stop, watchdog, fault)

TableReader = Callable[[int], tuple[bytes, bytes]]  # length -> raw bytes of table 1 and table 2


class PlcProgram:
    """State of FB EhesRig (its instance DB is retentive, like the DBs)."""

    def __init__(self, homing_cycles: int = I.HOMING_MIN_CYCLES):
        self.homing_cycles = int(homing_cycles)
        self.state = State.IDLE
        self.fault = Fault.NONE
        self.command_ack = 0
        self.command_result = CommandResult.OK
        self.cycle_count = 0
        self.run_id = 0
        self.sample_index = 0
        self.run_samples = 0
        self.checksum1 = 0
        self.checksum2 = 0
        self.checksum_length = 0
        self.watchdog_tripped = False
        self.estop_active = False
        self.heartbeat_ok = False
        self.out1 = 0
        self.out2 = 0
        self.valve_mask = 0
        self.table_length = 0
        self.expected_checksum = 0
        self.heartbeat_seen = 0
        self._hb_changed_at = -math.inf
        self._seq_seen = 0
        self._homing_left = 0
        self._verify_left = 0
        self._verify_busy = False
        self._verify_seq = 0
        self._verify_length = 0

    # ------------------------------------------------------------------ OB100
    def startup(self, ctrl: Control, now: float) -> list[str]:  # noqa: ARG002 - same signature as begin_cycle
        """Warm restart after STOP or power-up: nothing that was moving keeps moving."""
        events = []
        if self.state in (State.HOMING, State.RUNNING):
            self._to_fault(Fault.CPU_RESTART)
            events.append(RUN_ABORTED)
        self._verify_busy = False
        self._verify_left = 0
        self.out1 = self.out2 = 0
        self.heartbeat_seen = ctrl.heartbeat
        self.heartbeat_ok = False
        self._hb_changed_at = -math.inf  # no START until the host's heartbeat is seen changing again
        self._seq_seen = ctrl.command_seq  # commands written during STOP are not executed
        return events

    # ------------------------------------------------------------------ OB35
    @property
    def busy(self) -> bool:
        """True while cycles do work (homing, running, verifying); else cycles only wait."""
        return self.state in (State.HOMING, State.RUNNING) or self._verify_busy

    def begin_cycle(self, ctrl: Control, now: float, tables: TableReader) -> list[str]:
        events: list[str] = []
        # 1. heartbeat supervision
        if ctrl.heartbeat != self.heartbeat_seen:
            self.heartbeat_seen = ctrl.heartbeat
            self._hb_changed_at = now
        self.heartbeat_ok = (now - self._hb_changed_at) <= I.WATCHDOG_TIMEOUT_S
        # 2. e-stop (level)
        self.estop_active = ctrl.estop_requested
        if self.estop_active and self.state != State.FAULT:
            if self.state in (State.HOMING, State.RUNNING):
                events.append(RUN_ABORTED)
            self._to_fault(Fault.ESTOP)
        elif self.estop_active and self.fault == Fault.NONE:
            self.fault = Fault.ESTOP
        # 3. watchdog: only where outputs may be non-zero
        if self.state in (State.HOMING, State.RUNNING) and not self.heartbeat_ok:
            self.watchdog_tripped = True
            self._to_fault(Fault.WATCHDOG)
            events.append(RUN_ABORTED)
        # 4. phase ends
        if self.state == State.HOMING and self._homing_left <= 0:
            t1, t2 = tables(self.table_length)
            self.checksum1, self.checksum2 = I.checksum_bytes(t1), I.checksum_bytes(t2)
            self.checksum_length = self.table_length
            if self.checksum1 == self.expected_checksum and self.checksum2 == self.expected_checksum:
                self.state = State.RUNNING
                self.sample_index = 0
                events.append(RUN_STARTED)
            else:
                self._to_fault(Fault.CHECKSUM)
                events.append(RUN_ABORTED)
        elif self.state == State.RUNNING and self.sample_index >= self.run_samples:
            self.state = State.DONE
            events.append(RUN_DONE)
        if self._verify_busy and self._verify_left <= 0:
            t1, t2 = tables(self._verify_length)
            self.checksum1, self.checksum2 = I.checksum_bytes(t1), I.checksum_bytes(t2)
            self.checksum_length = self._verify_length
            self._verify_busy = False
            self._ack(self._verify_seq, CommandResult.OK)
        # 5. a new command
        if ctrl.command_seq != self._seq_seen:
            self._seq_seen = ctrl.command_seq
            events += self._execute(ctrl)
        return events

    def cycles_available(self, n: int) -> int:
        """How many of the next ``n`` cycles can be played before the program must decide again."""
        k = max(int(n), 1)
        if self.state == State.RUNNING:
            k = min(k, self.run_samples - self.sample_index)
        elif self.state == State.HOMING:
            k = min(k, self._homing_left)
        if self._verify_busy:
            k = min(k, self._verify_left)
        return max(k, 1)

    def end_cycles(self, k: int, out1: int, out2: int) -> None:
        self.cycle_count += k
        if self.state == State.RUNNING:
            self.sample_index += k
        elif self.state == State.HOMING:
            self._homing_left -= k
        if self._verify_busy:
            self._verify_left -= k
        self.out1, self.out2 = int(out1), int(out2)

    def raise_fault(self, fault: Fault) -> list[str]:
        """A fault detected outside the program logic (limit switch, internal error)."""
        events = [RUN_ABORTED] if self.state in (State.HOMING, State.RUNNING) else []
        self._to_fault(fault)
        self.out1 = self.out2 = 0
        return events

    # ------------------------------------------------------------------ helpers
    def _to_fault(self, fault: Fault) -> None:
        self.state = State.FAULT
        if self.fault == Fault.NONE:
            self.fault = fault

    def _ack(self, seq: int, result: CommandResult) -> None:
        self.command_ack = seq
        self.command_result = result

    def _execute(self, ctrl: Control) -> list[str]:
        seq = ctrl.command_seq
        bits = Command(ctrl.command & I.SEQUENCED_COMMANDS)
        if bin(int(bits)).count("1") != 1:
            self._ack(seq, CommandResult.BAD_COMMAND)
            return []
        if bits == Command.START:
            return self._start(ctrl, seq)
        if bits == Command.STOP:
            events = []
            if self.state in (State.HOMING, State.RUNNING):
                self.state = State.IDLE
                events.append(RUN_ABORTED)
            self._ack(seq, CommandResult.OK)
            return events
        if bits == Command.RESET:
            if ctrl.estop_requested:
                self._ack(seq, CommandResult.ESTOP_ACTIVE)
            elif self.state in (State.HOMING, State.RUNNING):
                self._ack(seq, CommandResult.BAD_STATE)
            else:
                self.state = State.IDLE
                self.fault = Fault.NONE
                self.watchdog_tripped = False
                self._ack(seq, CommandResult.OK)
            return []
        # VERIFY
        if self.state in (State.HOMING, State.RUNNING) or self._verify_busy:
            self._ack(seq, CommandResult.BAD_STATE)
        elif not 1 <= ctrl.table_length <= MAX_TABLE_SAMPLES:
            self._ack(seq, CommandResult.BAD_TABLE_LENGTH)
        else:
            self._verify_busy = True
            self._verify_seq = seq
            self._verify_length = ctrl.table_length
            self._verify_left = math.ceil(ctrl.table_length / I.CHECKSUM_WORDS_PER_CYCLE)
        return []

    def _start(self, ctrl: Control, seq: int) -> list[str]:
        if ctrl.estop_requested:
            result = CommandResult.ESTOP_ACTIVE
        elif self.state not in (State.IDLE, State.DONE) or self._verify_busy:
            result = CommandResult.BAD_STATE
        elif not 1 <= ctrl.table_length <= MAX_TABLE_SAMPLES:
            result = CommandResult.BAD_TABLE_LENGTH
        elif ctrl.run_samples < 1:
            result = CommandResult.BAD_RUN_SAMPLES
        elif ctrl.valve_mask not in (1, 2, 3):
            result = CommandResult.BAD_VALVE_MASK
        elif not self.heartbeat_ok:
            result = CommandResult.NO_HEARTBEAT
        else:
            self.valve_mask = ctrl.valve_mask
            self.table_length = ctrl.table_length
            self.run_samples = ctrl.run_samples
            self.expected_checksum = ctrl.expected_checksum
            self.run_id = I.wrap_dint(self.run_id + 1)
            self.sample_index = 0
            self._homing_left = max(self.homing_cycles, math.ceil(ctrl.table_length / I.CHECKSUM_WORDS_PER_CYCLE))
            self.state = State.HOMING
            self._ack(seq, CommandResult.OK)
            return []
        self._ack(seq, result)
        return []

    def status_block(self) -> StatusBlock:
        flags = StatusFlags(0)
        if self.watchdog_tripped:
            flags |= StatusFlags.WATCHDOG_TRIPPED
        if self.estop_active:
            flags |= StatusFlags.ESTOP_ACTIVE
        if self._verify_busy:
            flags |= StatusFlags.VERIFY_BUSY
        if self.heartbeat_ok:
            flags |= StatusFlags.HEARTBEAT_OK
        return StatusBlock(
            state=self.state, fault=self.fault, command_ack=self.command_ack, command_result=self.command_result,
            cycle_count=self.cycle_count, run_id=self.run_id, sample_index=self.sample_index,
            run_samples=self.run_samples, checksum1=self.checksum1, checksum2=self.checksum2,
            checksum_length=self.checksum_length, flags=flags, cpu_mode_word=int(I.CpuMode.RUN),
            out1=self.out1, out2=self.out2, valve_mask=self.valve_mask, table_length=self.table_length,
            heartbeat_seen=self.heartbeat_seen,
        )
