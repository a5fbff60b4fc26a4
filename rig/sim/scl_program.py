"""The PLC program as the interpreted SCL source (rig/plc/scl/execute.py) behind the twin's
interface (rig/sim/program.py), so that the emulator can run either: ``EmulatedPlc(program="scl")``.

Every emulator step is one 1 ms cycle here (``cycles_available`` is 1): ``begin_cycle`` copies
the control DB and the tables into the CPU's DB100/DB101, writes the inputs (PIB0; PIW260 as the
SM331's 0..27648 reading, the position unscaled: OB35 scales it again, so the SCL sees the
position to 2 counts), raises OB80/OB82 for each count the emulator's hooks added, and runs
OB35 and the OB1 passes that fall due (FB101 sums 64 words a pass; ``checksum_words_per_cycle``
sets how many words per ms OB1 gets through on average). Events (run started, done, aborted)
are read from FB100's state before and after the cycle.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, cast

import numpy as np

from rig.plc import interface as I
from rig.plc.interface import Fault, State, StatusBlock
from rig.plc.scl.execute import Cpu
from rig.sim.program_io import RUN_ABORTED, RUN_DONE, RUN_STARTED, Control, Inputs, TableReader

SOURCE = Path(__file__).resolve().parents[1] / "plc" / "s7" / "ehes_rig.scl"
WORDS_PER_PASS = 64  # FB101's CHECKSUM_WORDS
INSTANCE = 110  # FB100's instance DB
MOVING = (State.HOMING, State.RUNNING)
IDLE_INPUTS = Inputs()


def raw_of(position: int) -> int:
    """PIW260 (4-20 mA, 0..27648) for a position as OB35 hands it to FB100, codes unchanged."""
    if position in (I.AI_OVERFLOW, I.AI_UNDERFLOW):
        return position
    return max(-32768, min(32767, round((int(position) + 27648) / 2)))


class SclProgram:
    def __init__(self, checksum_words_per_cycle: int = I.EMULATED_CHECKSUM_WORDS_PER_CYCLE,
                 source: Path = SOURCE):
        self.cpu = Cpu.from_file(source)
        self.words_per_cycle = int(checksum_words_per_cycle)
        self._budget = 0
        self._cycles = 0  # Cycles as the twin shows it: counted at end_cycles
        self._overruns = 0
        self._diag = 0

    # ------------------------------------------------------------------ FB100's statics
    def _f(self, name: str) -> Any:
        return self.cpu.fields(INSTANCE)[name]

    def _status(self, name: str) -> int:
        return int(cast(int, self.cpu.fields(I.DB_STATUS)[name]))

    @property
    def state(self) -> State:
        return State(self._f("State"))

    @property
    def run_id(self) -> int:
        return int(self._f("RunId"))

    @run_id.setter
    def run_id(self, value: int) -> None:
        self.cpu.set_field(INSTANCE, "RunId", I.wrap_dint(int(value)))

    @property
    def cycle_count(self) -> int:
        """The cycles played, as the twin counts them: a cycle counts from ``end_cycles`` on (the
        emulator stamps a chunk with the count before it)."""
        return self._cycles

    @property
    def sample_index(self) -> int:
        return int(self._f("SampleIdx"))

    @property
    def run_samples(self) -> int:
        return int(self._f("RunLen"))

    @property
    def table_length(self) -> int:
        return int(self._f("TabLen"))

    @property
    def valve_mask(self) -> int:
        return int(self._f("Mask"))

    @property
    def enable(self) -> bool:
        return bool(self._f("Enable"))

    @property
    def trigger(self) -> bool:
        return bool(self._f("Trigger"))

    @property
    def out1(self) -> int:
        return self.cpu.output_word(256)

    @out1.setter
    def out1(self, value: int) -> None:  # the emulator's output disable in STOP
        struct.pack_into(">h", self.cpu.outputs, 256, int(value))

    @property
    def out2(self) -> int:
        return self.cpu.output_word(258)

    @out2.setter
    def out2(self, value: int) -> None:
        struct.pack_into(">h", self.cpu.outputs, 258, int(value))

    @property
    def homing_output(self) -> int:
        return self.out1 if self.state == State.HOMING else 0

    @property
    def heartbeat_seen(self) -> int:
        return int(self._f("HbSeen"))

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self._f("WdTripped"))

    @watchdog_tripped.setter
    def watchdog_tripped(self, value: bool) -> None:
        self.cpu.set_field(INSTANCE, "WdTripped", bool(value))
        flags = self._status("Flags")
        self.cpu.set_field(I.DB_STATUS, "Flags", (flags | 1) if value else (flags & ~1))

    @property
    def busy(self) -> bool:
        return self.state in MOVING or self._f("CsJob") == 1

    @property
    def q4(self) -> int:
        return self.cpu.output_byte(4)

    # ------------------------------------------------------------------ the cycle
    def _load(self, ctrl: Control, tables: TableReader, inputs: Inputs) -> None:
        db = self.cpu.db
        struct.pack_into(">hhhhhhiI", db[I.DB_CONTROL], 0, ctrl.command, ctrl.command_seq, ctrl.estop, ctrl.heartbeat,
                         ctrl.valve_mask, ctrl.table_length, ctrl.run_samples, ctrl.expected_checksum)
        t1, t2 = tables(I.WAVEFORM_SIZE // 4)
        db[I.DB_WAVEFORM][I.WAV_TABLE1:I.WAV_TABLE1 + len(t1)] = t1
        db[I.DB_WAVEFORM][I.WAV_TABLE2:I.WAV_TABLE2 + len(t2)] = t2
        self.cpu.set_input_byte(0, int(inputs.end_stop1_ok) | int(inputs.end_stop2_ok) << 1 | int(inputs.chain_ok) << 2)
        self.cpu.set_input_word(260, raw_of(inputs.position))
        for ob, attr, count in ((80, "_overruns", inputs.overruns), (82, "_diag", inputs.diag_events)):
            while getattr(self, attr) != count:  # each OB80/OB82 the emulator's hooks counted
                setattr(self, attr, 0 if getattr(self, attr) >= 32767 else getattr(self, attr) + 1)
                self.cpu.interrupt(ob)

    def startup(self, ctrl: Control, tick: int, inputs: Inputs | None = None) -> list[str]:
        before = self.state
        self._load(ctrl, lambda n: (b"", b""), inputs or IDLE_INPUTS)
        self.cpu.restart()
        self.cpu.start(tick)
        self._cycles = int(self._f("Cycles"))
        return [RUN_ABORTED] if before in MOVING else []

    def begin_cycle(self, ctrl: Control, tick: int, tables: TableReader, inputs: Inputs = IDLE_INPUTS) -> list[str]:
        before = self.state
        self._load(ctrl, tables, inputs)
        self._budget += self.words_per_cycle
        self.cpu.ob1_passes = self._budget // WORDS_PER_PASS
        self._budget -= self.cpu.ob1_passes * WORDS_PER_PASS
        self.cpu.cycle(tick)
        after = self.state
        if self.cpu.mode != "RUN":
            return [RUN_ABORTED] if before in MOVING else []
        if before == State.HOMING and after == State.RUNNING:
            return [RUN_STARTED]
        if before == State.RUNNING and after == State.DONE:
            return [RUN_DONE]
        if before in MOVING and after not in MOVING:
            return [RUN_ABORTED]
        return []

    def cycles_available(self, n: int, inputs_constant: bool = False) -> int:  # noqa: ARG002
        return 1

    def end_cycles(self, k: int, out1: int, out2: int, tables=None, positions=None, outputs=None) -> None:  # noqa: ARG002
        """The cycle ran whole in ``begin_cycle`` (OB35 and OB1); now it counts."""
        self._cycles = int(self._f("Cycles"))

    def run_outputs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` samples from the one this cycle played (DB104, masked, LIMITed as OB35 plays
        them); zeros outside a run."""
        if self.state != State.RUNNING:
            return np.zeros(k, np.int16), np.zeros(k, np.int16)
        n = max(1, self.table_length)
        idx = (self.sample_index - 1 + np.arange(k)) % n
        raw = bytes(self.cpu.db[I.DB_RUN_TABLES])
        out = []
        for bit, offset in ((1, I.WAV_TABLE1), (2, I.WAV_TABLE2)):
            t = np.frombuffer(raw[offset:offset + 2 * n], ">i2").astype(np.int32)
            out.append(np.clip(t[idx], -I.MAX_COUNTS, I.MAX_COUNTS).astype(np.int16) if self.valve_mask & bit
                       else np.zeros(k, np.int16))
        return out[0], out[1]

    def raise_fault(self, fault: Fault) -> list[str]:
        """A fault latched from outside the program (the emulator's own failure, a test's
        ``latch_fault``): FB100's State and FaultCode modified as a PG would, outputs 0."""
        events = [RUN_ABORTED] if self.state in MOVING else []
        cpu = self.cpu
        cpu.set_field(INSTANCE, "State", int(State.FAULT))
        if self._f("FaultCode") == 0:
            cpu.set_field(INSTANCE, "FaultCode", int(fault))
        for name, value in (("Out1", 0), ("Out2", 0), ("Trigger", False), ("Enable", False), ("QByte", 0)):
            cpu.set_field(INSTANCE, name, value)
        self.out1 = self.out2 = 0
        cpu.outputs[4] = 0
        cpu.set_field(I.DB_STATUS, "State", int(State.FAULT))
        cpu.set_field(I.DB_STATUS, "Fault", int(self._f("FaultCode")))
        cpu.set_field(I.DB_STATUS, "Out1", 0)
        cpu.set_field(I.DB_STATUS, "Out2", 0)
        cpu.set_field(I.DB_STATUS, "Flags", self._status("Flags") & ~0x20)
        return events

    def status_block(self) -> StatusBlock:
        return I.decode_status(bytes(self.cpu.db[I.DB_STATUS]))
