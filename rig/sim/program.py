"""The PLC program's state machine, as pure logic (no sockets, no model).

This is the Python twin of ``rig/plc/s7/ehes_rig.scl``: FB "EhesRig" in
OB35 and OB100, and the checksum engine FB101 in OB1. Both follow
``docs/plc-interface.md``; the sections below carry the SCL's step numbers.

One call of ``begin_cycle`` is the part of an OB35 cycle that reads the
control DB and the inputs and decides (steps 1 to 5, and step 6 while
homing); the emulator then plays ``cycles_available`` cycles in which nothing
can change (outputs from the table, or 0) and calls ``end_cycles``. With n = 1
this is exactly one OB35 cycle; larger n is the emulator's fast path. Homing
is played cycle by cycle when its output follows a moving position
(``inputs_constant=False``); with a constant position it is chunked up to the
next cycle in which the program could decide, which gives the same cycles.

``tick`` is SFC64 TIME_TCK: integer milliseconds modulo 2**31.

The OB1 engine's speed on the real CPU is whatever time OB35 leaves; the twin
assumes ``checksum_words_per_cycle`` words of each table per 1 ms cycle.
"""

from __future__ import annotations

import numpy as np

from rig.model.table import MAX_TABLE_SAMPLES
from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusBlock, StatusFlags
from rig.sim.program_io import (  # noqa: F401 - re-exported: the twin's public names
    JOB_HOMING, JOB_NONE, JOB_VERIFY, RUN_ABORTED, RUN_DONE, RUN_STARTED, ChecksumEngine, Control, Inputs,
    TableReader, tick_age,
)

IDLE_INPUTS = Inputs()  # a centred piston, switches and chain closed, no OB80/OB82 calls


class PlcProgram:
    """State of FB EhesRig (its instance DB is retentive, like the DBs)."""

    def __init__(self, homing_cycles: int = I.HOMING_MIN_CYCLES,
                 checksum_words_per_cycle: int = I.EMULATED_CHECKSUM_WORDS_PER_CYCLE):
        self.homing_cycles = int(homing_cycles)
        self.engine = ChecksumEngine(checksum_words_per_cycle)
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
        self.chain_open = False
        self.enable = False  # Q4.2
        self.heartbeat_ok = False
        self.out1 = 0
        self.out2 = 0
        self.trigger = False
        self.homing_output = 0
        self.valve_mask = 0
        self.table_length = 0
        self.expected_checksum = 0
        self.heartbeat_seen = 0
        self.overruns = 0
        self._hb_tick = 0
        self._hb_ever = False
        self._seq_seen = 0
        self._homing_left = 0
        self._homing_centred = 0
        self._homing_time = 0
        self._homing_from = 0  # |position| when homing started
        self._homing_centred_now = False
        self._homing_side = 0  # +1/-1: homing started on that end stop and it has not closed yet
        self._homing_on_stop = False  # homing started on an end stop and has not been seen to leave it
        self._homing_boost = False  # the deadband compensation (hysteresis)
        self._frozen_pos = 0
        self._frozen_time = 0
        self._verify_time = 0
        self._diag_seen = 0
        self._trigger_left = 0
        self._job = JOB_NONE
        self._cs_seq = 0
        self._verify_seq = 0
        self._overruns_seen = 0

    # ------------------------------------------------------------------ OB100
    def startup(self, ctrl: Control, tick: int, inputs: Inputs = IDLE_INPUTS) -> list[str]:  # noqa: ARG002
        """Warm restart after STOP or power-up: nothing that was moving keeps moving."""
        events = []
        if self.state in (State.HOMING, State.RUNNING):
            self._to_fault(Fault.CPU_RESTART)
            events.append(RUN_ABORTED)
        self._job = JOB_NONE  # an interrupted VERIFY is dropped, never acknowledged
        self.heartbeat_seen = ctrl.heartbeat
        self.heartbeat_ok = False
        self._hb_ever = False  # no START until the host's heartbeat is seen changing again
        self._seq_seen = ctrl.command_seq  # commands written during STOP are not executed
        self._overruns_seen = inputs.overruns
        self.overruns = inputs.overruns
        self._diag_seen = inputs.diag_events
        self._trigger_left = 0
        self.out1 = self.out2 = 0
        self.trigger = False
        self.enable = False
        return events

    # ------------------------------------------------------------------ OB35
    @property
    def verify_busy(self) -> bool:
        return self._job == JOB_VERIFY

    @property
    def busy(self) -> bool:
        """True while cycles do work (homing, running, verifying); else cycles only wait."""
        return self.state in (State.HOMING, State.RUNNING) or self._job == JOB_VERIFY

    def begin_cycle(self, ctrl: Control, tick: int, tables: TableReader, inputs: Inputs = IDLE_INPUTS) -> list[str]:  # noqa: ARG002
        events: list[str] = []
        # 1. heartbeat supervision, the age modulo 2**31 (TIME_TCK wraps)
        if ctrl.heartbeat != self.heartbeat_seen:
            self.heartbeat_seen = ctrl.heartbeat
            self._hb_tick = int(tick)
            self._hb_ever = True
        self.heartbeat_ok = self._hb_ever and tick_age(tick, self._hb_tick) <= I.WATCHDOG_MS
        if not self.heartbeat_ok:
            self._hb_ever = False  # stale stays stale until the heartbeat changes again
        # 2. e-stop (level), in every state: the host's request and the hardwired chain
        self.estop_active = ctrl.estop_requested
        if self.estop_active:
            self._fault_now(Fault.ESTOP, events)
        self.chain_open = not inputs.chain_ok
        if self.chain_open:  # no command clears this while the chain is open
            self._fault_now(Fault.ESTOP_CHAIN, events)
        # 3. faults where the outputs may be non-zero
        moving = self.state in (State.HOMING, State.RUNNING)
        if moving and not self.heartbeat_ok:
            self.watchdog_tripped = True
            self._fault_now(Fault.WATCHDOG, events)
        if moving and not self._end_stops_ok(inputs):
            self._fault_now(Fault.END_STOP, events)
        if moving and inputs.position in (I.AI_OVERFLOW, I.AI_UNDERFLOW):
            self._fault_now(Fault.SENSOR, events)
        if moving:
            self._frozen_step(int(inputs.position), self._driven(self.out1, self.out2))
            if self._frozen_time >= I.FROZEN_CYCLES:
                self._fault_now(Fault.POSITION_FROZEN, events)
        else:
            self._frozen_pos, self._frozen_time = int(inputs.position), 0
        if moving and inputs.overruns != self._overruns_seen:
            self._fault_now(Fault.OVERRUN, events)
        self._overruns_seen = self.overruns = inputs.overruns
        if moving and inputs.diag_events != self._diag_seen:
            self._fault_now(Fault.DIAGNOSTIC, events)
        self._diag_seen = inputs.diag_events
        # 4. phase ends; the OB1 engine has published our request when DoneSeq = CsSeq
        eng = self.engine
        cs_done = self._job != JOB_NONE and eng.done_seq == self._cs_seq
        if cs_done:
            self.checksum1, self.checksum2, self.checksum_length = eng.cs1, eng.cs2, eng.done_len
        if (self.state == State.HOMING and self._homing_left <= 0 and cs_done
                and self._homing_centred >= I.HOMING_CENTRED_CYCLES):
            self._job = JOB_NONE
            if self.checksum1 == self.expected_checksum and self.checksum2 == self.expected_checksum:
                self.state = State.RUNNING
                self.sample_index = 0
                self._trigger_left = I.TRIGGER_CYCLES
                events.append(RUN_STARTED)
            else:
                self._fault_now(Fault.CHECKSUM, events)
        elif self.state == State.HOMING and self._homing_time >= I.HOMING_MAX_CYCLES:
            self._fault_now(Fault.HOMING_TIMEOUT, events)
        elif self.state == State.RUNNING and self.sample_index >= self.run_samples:
            self.state = State.DONE
            events.append(RUN_DONE)
        if self._job == JOB_VERIFY and cs_done:
            self._job = JOB_NONE
            self._ack(self._verify_seq, CommandResult.OK)
        elif self._job == JOB_VERIFY:
            self._verify_time += 1
            if self._verify_time >= I.VERIFY_MAX_CYCLES:  # OB1 starved or the job lost
                self._job = JOB_NONE
                self._ack(self._verify_seq, CommandResult.VERIFY_TIMEOUT)
        # 5. a new command
        if ctrl.command_seq != self._seq_seen:
            self._seq_seen = ctrl.command_seq
            events += self._execute(ctrl, inputs)
        if self._job == JOB_HOMING and self.state != State.HOMING:
            self._job = JOB_NONE  # homing ended: nobody waits for that checksum pass
        # 6. while homing, this cycle's output: P controller on valve 1, in DINT, with the deadband
        # compensation and its hysteresis (on outside the tolerance, off inside half of it),
        # clamped to 1 V
        if self.state == State.HOMING:
            pos = int(inputs.position)
            if abs(pos) > I.HOMING_TOL_COUNTS:
                self._homing_boost = True
            elif abs(pos) <= I.HOMING_BAND_COUNTS:
                self._homing_boost = False
            u = -I.HOMING_GAIN * pos
            if self._homing_boost and pos > 0:
                u -= I.HOMING_DEADBAND_COUNTS
            elif self._homing_boost and pos < 0:
                u += I.HOMING_DEADBAND_COUNTS
            self.homing_output = max(-I.HOMING_CLAMP_COUNTS, min(I.HOMING_CLAMP_COUNTS, u))
            self._homing_centred_now = abs(int(inputs.position)) <= I.HOMING_TOL_COUNTS
            self._homing_centred = self._homing_centred + 1 if self._homing_centred_now else 0
            self._homing_left -= 1
            self._homing_time += 1
        else:
            self.homing_output = 0
        if self.state != State.RUNNING:
            self._trigger_left = 0
        self.enable = inputs.chain_ok and self.state in (State.HOMING, State.RUNNING)  # Q4.2
        return events

    def run_outputs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Step 6 while RUNNING for the next ``k`` cycles: the PLC's copy (DB104) at SampleIndex mod
        TableLength, masked, LIMITed to +-27648; zeros in any other state."""
        if self.state != State.RUNNING:
            return np.zeros(k, np.int16), np.zeros(k, np.int16)
        n = 2 * self.table_length
        idx = (self.sample_index + np.arange(k)) % self.table_length
        out = []
        for bit, raw in ((1, self.engine.copy1), (2, self.engine.copy2)):
            if self.valve_mask & bit:
                t = np.frombuffer(bytes(raw[:n]), ">i2").astype(np.int32)
                out.append(np.clip(t[idx], -I.MAX_COUNTS, I.MAX_COUNTS).astype(np.int16))
            else:
                out.append(np.zeros(k, np.int16))
        return out[0], out[1]

    @property
    def q4(self) -> int:
        """Byte Q4 as OB35 leaves it (FB100's QByte): bit 0 the trigger, bit 2 the valve enable.
        While OB35 runs it is ``q4 | 0x02`` (Q4.1): the trigger and the enable keep their state."""
        return (0x01 if self.trigger else 0) | (0x04 if self.enable else 0)

    def cycles_available(self, n: int, inputs_constant: bool = False) -> int:
        """How many of the next ``n`` cycles can be played before the program must decide again.

        While homing that is 1, unless the inputs stay as they are (``inputs_constant``): then up
        to the first cycle in which a homing condition (minimum, centred count, checksum,
        timeout) can change."""
        k = max(int(n), 1)
        if self.state == State.RUNNING:
            k = min(k, self.run_samples - self.sample_index)
            if self._trigger_left > 0:
                k = min(k, self._trigger_left)
            # step 3's frozen position: should the reading stay the same while driven, the cycle
            # FROZEN_CYCLES - FrozenTime after this one faults; the chunk ends before it (a stuck
            # transducer otherwise kept the outputs live up to a chunk after the SCL's fault)
            k = min(k, max(1, I.FROZEN_CYCLES - self._frozen_time))
        elif self.state == State.HOMING:
            if not inputs_constant:
                return 1
            # each horizon: the further cycles after this one until the next cycle's step 4 sees the
            # condition change; 0 (the condition changes at the very next cycle) plays this cycle only
            horizons = [I.HOMING_MAX_CYCLES - self._homing_time]
            if self._homing_time <= 1:  # START was this cycle: the next is the first whose step 3 checks
                horizons.append(0)      # the homing's inputs (a sensor code, an end stop): it decides
            if self._homing_on_stop:
                horizons.append(max(0, I.HOMING_LEAVE_MAX_CYCLES - self._homing_time))
            if self._driven(self.homing_output, 0):  # the same reading while driven: frozen after
                horizons.append(max(0, I.FROZEN_CYCLES - self._frozen_time - 1))
            if self._homing_left >= 0:  # HomingLeft <= 0 turns true after that many cycles
                horizons.append(self._homing_left)
            if self._homing_centred_now and self._homing_centred <= I.HOMING_CENTRED_CYCLES:
                horizons.append(I.HOMING_CENTRED_CYCLES - self._homing_centred)
            if self._job != JOB_NONE and self.engine.cycles_left() > 0:
                horizons.append(self.engine.cycles_left() - 1)
            k = min(k, 1 + max(0, min(horizons)))
        if self._job != JOB_NONE:
            left = self.engine.cycles_left()
            if left > 0:
                k = min(k, left)
        if self._job == JOB_VERIFY:
            k = min(k, max(1, I.VERIFY_MAX_CYCLES - self._verify_time))
        return max(k, 1)

    def end_cycles(self, k: int, out1: int, out2: int, tables: TableReader | None = None,
                   positions=None, outputs=None) -> None:
        """``k`` cycles were played with these last outputs; OB1 ran the checksum engine meanwhile.

        ``positions``: what the transducer read at the start of each of the k - 1 further cycles
        (None: the same as this cycle's), ``outputs``: the (u1, u2) arrays of the k cycles (None:
        all as the last); step 3's frozen-position count follows them."""
        moving = self.state in (State.HOMING, State.RUNNING)
        if moving and k > 1:
            u1 = np.full(k, int(out1)) if outputs is None else np.asarray(outputs[0], np.int64)
            u2 = np.full(k, int(out2)) if outputs is None else np.asarray(outputs[1], np.int64)
            for j in range(1, k):
                pos = self._frozen_pos if positions is None else int(positions[j - 1])
                self._frozen_step(pos, self._driven(u1[j - 1], u2[j - 1]))
        if self._job == JOB_VERIFY:
            self._verify_time += k - 1
        self.cycle_count += k
        if self.state == State.RUNNING:
            self.sample_index += k
            self.trigger = self._trigger_left > 0
            self._trigger_left = max(0, self._trigger_left - k)
        else:
            self.trigger = False
        if self.state == State.HOMING and k > 1:  # step 6 of the k - 1 further cycles, same position
            self._homing_centred = self._homing_centred + (k - 1) if self._homing_centred_now else 0
            self._homing_left -= k - 1
            self._homing_time += k - 1
        if tables is not None:
            self.engine.run(k, tables)
        self.out1, self.out2 = int(out1), int(out2)

    def raise_fault(self, fault: Fault) -> list[str]:
        """A fault detected outside the program logic (the emulator's own failure)."""
        events = [RUN_ABORTED] if self.state in (State.HOMING, State.RUNNING) else []
        self._to_fault(fault)
        self.out1 = self.out2 = 0
        self.trigger = False
        self.enable = False
        return events

    # ------------------------------------------------------------------ helpers
    def _end_stops_ok(self, inputs: Inputs) -> bool:
        """Step 3's end stops. Homing that started on one may leave that one, only until it has closed
        once and never further out than where it started; by HOMING_LEAVE_MAX it must have left it."""
        apos = abs(int(inputs.position))
        if self.state == State.HOMING and self._homing_side != 0:
            if (self._homing_side > 0 and inputs.end_stop1_ok) or (self._homing_side < 0 and inputs.end_stop2_ok):
                self._homing_side = 0  # released once: from now on that switch faults like the other
        if self.state == State.HOMING and self._homing_side > 0:
            ok = inputs.end_stop2_ok and apos <= self._homing_from + I.HOMING_TOL_COUNTS
        elif self.state == State.HOMING and self._homing_side < 0:
            ok = inputs.end_stop1_ok and apos <= self._homing_from + I.HOMING_TOL_COUNTS
        else:
            ok = inputs.end_stop_ok
        if self.state == State.HOMING and self._homing_on_stop and self._homing_time >= I.HOMING_LEAVE_MAX_CYCLES:
            if self._homing_side != 0 or apos > self._homing_from - I.HOMING_TOL_COUNTS:
                ok = False
            else:
                self._homing_on_stop = False
        return ok

    @staticmethod
    def _driven(out1, out2) -> bool:
        return abs(int(out1)) >= I.FROZEN_DRIVE_COUNTS or abs(int(out2)) >= I.FROZEN_DRIVE_COUNTS

    def _frozen_step(self, position: int, driven: bool) -> None:
        if position != self._frozen_pos:
            self._frozen_pos, self._frozen_time = position, 0
        elif driven:
            self._frozen_time += 1

    def _to_fault(self, fault: Fault) -> None:
        self.state = State.FAULT
        if self.fault == Fault.NONE:
            self.fault = fault

    def _fault_now(self, fault: Fault, events: list[str]) -> None:
        if self.state in (State.HOMING, State.RUNNING):
            events.append(RUN_ABORTED)
        self._to_fault(fault)

    def _ack(self, seq: int, result: CommandResult) -> None:
        self.command_ack = seq
        self.command_result = result

    def _new_job(self, job: int, length: int, copy: bool = False) -> None:
        self._cs_seq = 1 if self._cs_seq >= 32767 else self._cs_seq + 1
        self._job = job
        self.engine.request(self._cs_seq, length, copy)

    def _execute(self, ctrl: Control, inputs: Inputs) -> list[str]:
        seq = ctrl.command_seq
        bits = Command(ctrl.command & I.SEQUENCED_COMMANDS)
        if bits not in (Command.START, Command.STOP, Command.RESET, Command.VERIFY):
            self._ack(seq, CommandResult.BAD_COMMAND)
            return []
        if bits == Command.START:
            return self._start(ctrl, seq, inputs)
        if bits == Command.STOP:
            events = []
            if self._job == JOB_VERIFY:
                self._job = JOB_NONE  # a busy VERIFY is dropped, never acknowledged
            if self.state in (State.HOMING, State.RUNNING):
                self.state = State.IDLE
                events.append(RUN_ABORTED)
            self._ack(seq, CommandResult.OK)
            return events
        if bits == Command.RESET:
            if self._job == JOB_VERIFY:
                self._job = JOB_NONE  # e.g. after a DB reload: START is free again
            if ctrl.estop_requested:
                self._ack(seq, CommandResult.ESTOP_ACTIVE)
            elif self.chain_open:
                self._ack(seq, CommandResult.CHAIN_OPEN)
            elif self.state in (State.HOMING, State.RUNNING):
                self._ack(seq, CommandResult.BAD_STATE)
            else:
                self.state = State.IDLE
                self.fault = Fault.NONE
                self.watchdog_tripped = False
                self._ack(seq, CommandResult.OK)
            return []
        # VERIFY: acknowledged when the OB1 engine has published the checksums
        if self.state in (State.HOMING, State.RUNNING) or self._job == JOB_VERIFY:
            self._ack(seq, CommandResult.BAD_STATE)
        elif not 1 <= ctrl.table_length <= MAX_TABLE_SAMPLES:
            self._ack(seq, CommandResult.BAD_TABLE_LENGTH)
        else:
            self._verify_seq = seq
            self._verify_time = 0
            self._new_job(JOB_VERIFY, ctrl.table_length)
        return []

    def _start(self, ctrl: Control, seq: int, inputs: Inputs) -> list[str]:
        if ctrl.estop_requested:
            result = CommandResult.ESTOP_ACTIVE
        elif self.chain_open:
            result = CommandResult.CHAIN_OPEN
        elif self.state not in (State.IDLE, State.DONE) or self._job == JOB_VERIFY:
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
            self._homing_left = self.homing_cycles
            self._homing_centred = 0
            self._homing_time = 0
            pos = int(inputs.position)
            self._homing_from = abs(pos)
            self._homing_boost = False
            self._homing_side = 0
            if abs(pos) >= I.HOMING_ESCAPE_COUNTS and pos > 0 and not inputs.end_stop1_ok:
                self._homing_side = 1
            elif abs(pos) >= I.HOMING_ESCAPE_COUNTS and pos < 0 and not inputs.end_stop2_ok:
                self._homing_side = -1
            self._homing_on_stop = self._homing_side != 0
            self._new_job(JOB_HOMING, ctrl.table_length, copy=True)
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
        if self._job == JOB_VERIFY:
            flags |= StatusFlags.VERIFY_BUSY
        if self.heartbeat_ok:
            flags |= StatusFlags.HEARTBEAT_OK
        if self.chain_open:
            flags |= StatusFlags.CHAIN_OPEN
        if self.enable:
            flags |= StatusFlags.ENABLE
        return StatusBlock(
            state=self.state, fault=self.fault, command_ack=self.command_ack, command_result=self.command_result,
            cycle_count=self.cycle_count, run_id=self.run_id, sample_index=self.sample_index,
            run_samples=self.run_samples, checksum1=self.checksum1, checksum2=self.checksum2,
            checksum_length=self.checksum_length, flags=flags, cpu_mode_word=int(I.CpuMode.RUN),
            out1=self.out1, out2=self.out2, valve_mask=self.valve_mask, table_length=self.table_length,
            heartbeat_seen=self.heartbeat_seen, overruns=self.overruns,
            program_version=I.PROGRAM_VERSION, magic=I.PROGRAM_MAGIC,
        )
