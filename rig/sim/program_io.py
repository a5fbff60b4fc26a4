"""What OB35 reads (the control DB, the modules' inputs) and FB101, the OB1 checksum engine, for the
PLC program's twin (rig/sim/program.py, which re-exports everything here)."""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Callable

from rig.model.table import MAX_TABLE_SAMPLES
from rig.plc import interface as I
from rig.plc.interface import Command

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


@dataclass(frozen=True)
class Inputs:
    """What OB35 reads from the modules: the position (PIW260 scaled by OB35 to +-27648, or the
    SM331's 7FFFH/8000H code), the end stops and the e-stop chain (PIB0, NC contacts), and the
    counts of OB80 and OB82 in DB103."""

    position: int = 0
    end_stop1_ok: bool = True  # I0.0, the limit switch at the + end (False: reached)
    overruns: int = 0  # DB103.Overruns, counted by OB80 (wrapping 32767 -> 0)
    end_stop2_ok: bool = True  # I0.1, the limit switch at the - end
    chain_ok: bool = True  # I0.2, the hardwired e-stop chain (False: open)
    diag_events: int = 0  # DB103.DiagEvents, counted by OB82 (wrapping)

    @classmethod
    def on_end_stop(cls, position: int, **kw) -> "Inputs":
        """The piston at ``position`` with the limit switch of that side open (+ for position >= 0)."""
        side = {"end_stop1_ok": False} if int(position) >= 0 else {"end_stop2_ok": False}
        return cls(position=int(position), **side, **kw)

    @property
    def end_stop_ok(self) -> bool:
        """Neither limit switch reached."""
        return self.end_stop1_ok and self.end_stop2_ok


# Events the emulator acts on
RUN_STARTED = "run_started"  # first RUNNING cycle follows: centre the model, trigger the VIBXPERT
RUN_DONE = "run_done"  # the run played all its samples
RUN_ABORTED = "run_aborted"  # homing or running ended early (stop, e-stop, watchdog, fault)

# What the checksum job is for (FB100's CsJob)
JOB_NONE, JOB_VERIFY, JOB_HOMING = 0, 1, 2

TableReader = Callable[[int], tuple[bytes, bytes]]  # length -> raw bytes of table 1 and table 2


def tick_age(now: int, then: int) -> int:
    """``now - then`` in TIME_TCK milliseconds, modulo 2**31 as the SCL takes it (TIME_TCK wraps)."""
    return (int(now) - int(then)) % I.TICK_MODULUS_MS


class ChecksumEngine:
    """FB101 in OB1: Adler-32 of both tables, a bounded number of words per pass, with DB103's handshake."""

    def __init__(self, words_per_cycle: int):
        self.words_per_cycle = int(words_per_cycle)
        self.req_seq = 0  # DB103
        self.req_len = 0
        self.req_copy = False
        self.copy1 = bytearray(2 * MAX_TABLE_SAMPLES)  # DB104, the PLC's own tables
        self.copy2 = bytearray(2 * MAX_TABLE_SAMPLES)
        self._copy = False
        self.done_seq = 0
        self.done_len = 0
        self.cs1 = 0
        self.cs2 = 0
        self._seq = 0  # DB111
        self._len = 0
        self._idx = 0
        self._a1 = 1
        self._a2 = 1
        self._busy = False

    def request(self, seq: int, length: int, copy: bool = False) -> None:
        """FB100's side: DoneSeq := 0, ReqLen, ReqCopy, then ReqSeq."""
        self.done_seq = 0
        self.req_len = int(length)
        self.req_copy = bool(copy)
        self.req_seq = int(seq)

    def cycles_left(self) -> int:
        """OB35 cycles until the current request is published (0 if nothing is being summed)."""
        if self.req_seq != self._seq:
            return math.ceil(max(0, min(self.req_len, MAX_TABLE_SAMPLES)) / self.words_per_cycle) or 1
        if not self._busy:
            return 0
        return math.ceil((self._len - self._idx) / self.words_per_cycle) or 1

    def run(self, cycles: int, tables: TableReader) -> None:
        """The OB1 passes that fit into ``cycles`` OB35 cycles; the tables are read as the engine goes."""
        if self.req_seq != self._seq:
            self._seq = self.req_seq
            self._len = max(0, min(self.req_len, MAX_TABLE_SAMPLES))
            self._copy = self.req_copy
            self._idx = 0
            self._a1 = self._a2 = 1
            self._busy = self._seq != 0
        if not self._busy:
            return
        end = min(self._len, self._idx + max(int(cycles), 1) * self.words_per_cycle)
        t1, t2 = tables(end)
        a, b = 2 * self._idx, 2 * end
        if self._copy:  # a homing's job: copy into DB104 and sum the copy
            self.copy1[a:b] = t1[a:b]
            self.copy2[a:b] = t2[a:b]
            t1, t2 = bytes(self.copy1), bytes(self.copy2)
        self._a1 = zlib.adler32(t1[a:b], self._a1)
        self._a2 = zlib.adler32(t2[a:b], self._a2)
        self._idx = end
        if self._idx >= self._len:
            self.cs1, self.cs2 = self._a1 & 0xFFFFFFFF, self._a2 & 0xFFFFFFFF
            self.done_len = self._len
            self.done_seq = self._seq
            self._busy = False
