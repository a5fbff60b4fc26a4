"""The data-block interface between the service and the PLC program.

This module is the single source of truth for DB numbers, byte offsets,
command bits, states, fault codes and the table checksum. The client
(``rig.plc.client``) and the emulator (``rig/sim``) import it; the SCL
source (``rig/plc/s7/ehes_rig.scl``) and ``docs/plc-interface.md`` mirror it
and ``tests/integration/test_emulator.py`` checks that the SCL declares the same offsets.

All values are big-endian, as the S7 stores them. INT is int16, DINT int32,
DWORD uint32.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import numpy as np

from rig.model.table import FULL_SCALE_COUNTS, MAX_TABLE_SAMPLES

# --- connection ------------------------------------------------------------
RACK = 0
SLOT = 2
DEFAULT_PORT = 102
CPU_PDU_BYTES = 240  # what a CPU 314 negotiates

# --- timing ------------------------------------------------------------------
CYCLE_S = 1e-3  # OB35 period, T_s
HEARTBEAT_PERIOD_S = 0.100  # host increments the heartbeat this often
WATCHDOG_TIMEOUT_S = 0.500  # PLC trips when the heartbeat is unchanged for longer
TICK_MODULUS_MS = 2**31  # SFC64 TIME_TCK counts 0..2**31-1 ms, then wraps to 0
TICK_RESOLUTION_MS = 10  # TIME_TCK resolution on most S7-300 CPUs: the watchdog trips after 500..510 ms
WATCHDOG_MS = 500  # WATCHDOG_TIMEOUT_S as the SCL's integer constant
CHECKSUM_WORDS_PER_PASS = 64  # per table and OB1 cycle: the checksum engine runs in OB1, not in OB35
EMULATED_CHECKSUM_WORDS_PER_CYCLE = 32  # the twin's assumption for the OB1 engine's rate (per table and ms)
HOMING_MIN_CYCLES = 100  # homing lasts at least this long (and until the checksums are done)
HOMING_MAX_CYCLES = 30000  # then Fault.HOMING_TIMEOUT (30 s: from an end stop at 1 V through a 0.8 V overlap takes ~19 s)
HOMING_CENTRED_CYCLES = 50  # consecutive cycles within HOMING_TOL_COUNTS before the run may start
HOMING_TOL_COUNTS = 277  # of the position transducer (about 0.5 mm)
HOMING_GAIN = 4  # P controller on valve 1: out = -HOMING_GAIN * position, computed in DINT
HOMING_CLAMP_COUNTS = 2765  # |out| <= 1 V while homing
HOMING_BAND_COUNTS = HOMING_TOL_COUNTS // 2  # outside it the homing output gets the deadband compensation
HOMING_DEADBAND_COUNTS = 2212  # 0.8 V more, so spool overlap below the 1 V clamp cannot stall homing
HOMING_ESCAPE_COUNTS = 20736  # 75 % of full scale: homing may leave an open end stop it started beyond
HOMING_LEAVE_MAX_CYCLES = 5000  # homing from an end stop: by then the switch has closed and |pos| fell by HOMING_TOL
VERIFY_MAX_CYCLES = 5000  # a VERIFY not published by then is dropped and answered VERIFY_TIMEOUT
FROZEN_DRIVE_COUNTS = 2765  # a valve driven at >= 1 V must move the piston ...
FROZEN_CYCLES = 250  # ... so the position may not read the same for this many such cycles (POSITION_FROZEN)
TRIGGER_CYCLES = 10  # the VIBXPERT trigger (Q4.0) is held high for the first 10 ms of a run
AI_OVERFLOW = 0x7FFF  # SM331: value beyond the measuring range
AI_UNDERFLOW = -0x8000  # SM331: below it, or wire break (8000H as an INT)
POSITION_FULL_SCALE_COUNTS = 27648  # the position as FB100 gets it (OB35 scales 4-20 mA): +-27648 = +-stroke/2

# --- data blocks -------------------------------------------------------------
DB_CONTROL = 100
DB_WAVEFORM = 101
DB_STATUS = 102
DB_RUN_TABLES = 104  # the PLC's own copy of DB101, made and summed during homing, played by OB35; never written by the host

# Control DB (written by the host, read by the PLC)
CTL_COMMAND = 0  # INT  command bits, executed once per new COMMAND_SEQ
CTL_COMMAND_SEQ = 2  # INT  host increments (1..32767) to issue the command word
CTL_ESTOP = 4  # INT  non-zero = e-stop request; level, checked every cycle
CTL_HEARTBEAT = 6  # INT  host increments every 100 ms
CTL_VALVE_MASK = 8  # INT  bit 0 valve 1, bit 1 valve 2
CTL_TABLE_LENGTH = 10  # INT  samples per table, 1..2000
CTL_RUN_SAMPLES = 12  # DINT samples to play, >= 1
CTL_EXPECTED_CHECKSUM = 16  # DWORD checksum of the table the host sent
CONTROL_SIZE = 32  # bytes 20..31 reserved (0)

# Waveform DB: two INT tables of MAX_TABLE_SAMPLES each
WAV_TABLE1 = 0
WAV_TABLE2 = 2 * MAX_TABLE_SAMPLES
WAVEFORM_SIZE = 4 * MAX_TABLE_SAMPLES

# Status DB (written by the PLC every cycle, read by the host)
ST_STATE = 0  # INT  State
ST_FAULT = 2  # INT  Fault (the first fault since the last reset)
ST_COMMAND_ACK = 4  # INT  last COMMAND_SEQ executed (VERIFY: when the checksums are published)
ST_COMMAND_RESULT = 6  # INT  CommandResult of that command
ST_CYCLE_COUNT = 8  # DINT OB35 cycles since start-up (wraps)
ST_RUN_ID = 12  # DINT incremented at every accepted START; the export's Measurement ID
ST_SAMPLE_INDEX = 16  # DINT samples played in the current/last run
ST_RUN_SAMPLES = 20  # DINT accepted run length
ST_CHECKSUM1 = 24  # DWORD checksum of table 1 as the PLC sees it
ST_CHECKSUM2 = 28  # DWORD checksum of table 2 as the PLC sees it
ST_CHECKSUM_LENGTH = 32  # INT  samples covered by CHECKSUM1/2
ST_FLAGS = 34  # INT  StatusFlags
ST_CPU_MODE = 36  # INT  8 = RUN, written by the running program (see CpuMode)
ST_OUT1 = 38  # INT  counts on SM332 channel 0 (valve 1) this cycle
ST_OUT2 = 40  # INT  counts on SM332 channel 1 (valve 2) this cycle
ST_VALVE_MASK = 42  # INT  accepted valve mask
ST_TABLE_LENGTH = 44  # INT  accepted table length
ST_HEARTBEAT_SEEN = 46  # INT  last heartbeat value the PLC saw
ST_OVERRUNS = 48  # INT  OB80 (time error) calls, wrapping 32767 -> 0
ST_PROGRAM_VERSION = 50  # INT  PROGRAM_VERSION of the program that writes this DB
ST_MAGIC = 52  # DWORD PROGRAM_MAGIC
STATUS_SIZE = 56

DB_SIZES = {DB_CONTROL: CONTROL_SIZE, DB_WAVEFORM: WAVEFORM_SIZE, DB_STATUS: STATUS_SIZE}

# The program signature: the client writes nothing to a PLC whose DB102 does not carry both.
PROGRAM_VERSION = 3  # 3: e-stop chain input, valve enable output, DB104 run tables
PROGRAM_MAGIC = 0x45484553  # 'EHES'

_STATUS_FMT = ">hhhhiiiiIIhhhhhhhhhhI"
assert struct.calcsize(_STATUS_FMT) == STATUS_SIZE


class Command(IntFlag):
    START = 0x0001
    STOP = 0x0002
    ESTOP = 0x0004  # level, like the ESTOP word (for a VAT table / HMI); the client uses CTL_ESTOP
    RESET = 0x0008
    VERIFY = 0x0010


SEQUENCED_COMMANDS = Command.START | Command.STOP | Command.RESET | Command.VERIFY


class State(IntEnum):
    IDLE = 0
    HOMING = 1
    RUNNING = 2
    DONE = 3
    FAULT = 4


class Fault(IntEnum):
    NONE = 0
    ESTOP = 1
    WATCHDOG = 2
    CHECKSUM = 3  # at START the tables did not match the expected checksum
    CPU_RESTART = 4  # the CPU went through STOP while homing or running
    HOMING_TIMEOUT = 5
    END_STOP = 6  # a limit switch: the piston reached the end of stroke
    INTERNAL = 7  # the emulator's own failure; the SCL has no such code
    SENSOR = 8  # the position transducer reads SM331 overflow 7FFFH or underflow/wire break 8000H
    OVERRUN = 9  # OB80: OB35 overran its 1 ms cycle, so the run's timing is not what was asked
    POSITION_FROZEN = 10  # the position read the same while a valve was driven at >= 1 V (broken/stuck transducer)
    DIAGNOSTIC = 11  # OB82: a module diagnostic interrupt (SM331 wire break) while homing or running
    ESTOP_CHAIN = 12  # the hardwired e-stop chain (I0.2) is or was open


# Who clears a fault (docs/plc-interface.md, "Who clears a fault"). The host's recovery after a
# failed point (rig.sweep.plc_driver.PlcDriver.recover) may clear only these by itself: nothing
# physical happened (the tables the PLC summed at START were not the verified ones; the next
# point uploads and verifies again). It may also clear an e-stop that this host wrote itself on
# its safety path (PlcClient.outputs_zero: its own timeout or an unexpected error). Every other
# fault, every e-stop of a person (the API, the dashboard, an HMI's Command bit 2, a host it does
# not know) and any code it does not know waits for a person's reset.
HOST_CLEARABLE_FAULTS = frozenset({Fault.CHECKSUM})

FAULT_TEXT = {
    Fault.NONE: "no fault",
    Fault.ESTOP: "emergency stop",
    Fault.WATCHDOG: f"watchdog: host heartbeat unchanged for more than {WATCHDOG_TIMEOUT_S * 1e3:g} ms",
    Fault.CHECKSUM: "waveform tables did not match the expected checksum at start",
    Fault.CPU_RESTART: "the CPU went through STOP during a run",
    Fault.HOMING_TIMEOUT: "homing did not centre the piston in time",
    Fault.END_STOP: "end stop reached: the piston hit the end of stroke",
    Fault.INTERNAL: "internal PLC program error",
    Fault.SENSOR: "position transducer out of range or wire break (SM331 7FFFH/8000H)",
    Fault.OVERRUN: "the PLC's 1 ms cycle overran (OB80); the run's timing cannot be trusted",
    Fault.POSITION_FROZEN: "the position transducer did not change while a valve was driven (broken or stuck transducer)",
    Fault.DIAGNOSTIC: "a module diagnostic interrupt (OB82), e.g. a wire break of the position transducer",
    Fault.ESTOP_CHAIN: "the hardwired e-stop chain opened; close it, then reset",
}


class CommandResult(IntEnum):
    OK = 0
    BAD_STATE = 1  # not allowed in the current state
    BAD_TABLE_LENGTH = 2
    BAD_RUN_SAMPLES = 3
    BAD_VALVE_MASK = 4
    NO_HEARTBEAT = 5  # START without a live heartbeat
    BAD_COMMAND = 6  # zero or several sequenced bits
    ESTOP_ACTIVE = 7  # START or RESET while the e-stop request is still set
    VERIFY_TIMEOUT = 8  # the VERIFY's checksums were not published within VERIFY_MAX_CYCLES
    CHAIN_OPEN = 9  # START or RESET while the hardwired e-stop chain is open


RESULT_TEXT = {
    CommandResult.OK: "ok",
    CommandResult.BAD_STATE: "not allowed in the PLC's current state",
    CommandResult.BAD_TABLE_LENGTH: f"table length must be 1..{MAX_TABLE_SAMPLES}",
    CommandResult.BAD_RUN_SAMPLES: "run length must be at least 1 sample",
    CommandResult.BAD_VALVE_MASK: "valve mask must be 1 (valve 1), 2 (valve 2) or 3 (both)",
    CommandResult.NO_HEARTBEAT: "no live host heartbeat",
    CommandResult.BAD_COMMAND: "the command word must hold exactly one of START, STOP, RESET, VERIFY",
    CommandResult.ESTOP_ACTIVE: "the e-stop request is still set",
    CommandResult.VERIFY_TIMEOUT: f"the PLC's checksum engine did not finish within {VERIFY_MAX_CYCLES} ms",
    CommandResult.CHAIN_OPEN: "the hardwired e-stop chain is open",
}


class StatusFlags(IntFlag):
    WATCHDOG_TRIPPED = 0x0001
    ESTOP_ACTIVE = 0x0002
    VERIFY_BUSY = 0x0004
    HEARTBEAT_OK = 0x0008
    CHAIN_OPEN = 0x0010  # I0.2: the hardwired e-stop chain is open
    ENABLE = 0x0020  # Q4.2: the valve (and pump) enable output is on (HOMING, RUNNING, chain closed)


class CpuMode(IntEnum):
    """CPU operating mode as SZL 0x0424 reports it (byte 3 of the record, snap7's convention)."""

    UNKNOWN = 0
    STOP = 4
    RUN = 8


class ValveMask(IntEnum):
    VALVE1 = 1  # "single": valve 1 driven, valve 2 at 0 V
    VALVE2 = 2
    BOTH = 3  # "dual"


MIN_COUNTS = -FULL_SCALE_COUNTS
MAX_COUNTS = FULL_SCALE_COUNTS


def table_checksum(counts) -> int:
    """Adler-32 (zlib) of the table as stored in the DB: big-endian INT words.

    Bytes, not words, are summed, so no two INT values alias (a 16-bit
    Fletcher sum would not tell 0 from -1). The SCL computes the same sum
    byte by byte; an empty table gives 1.
    """
    arr = np.asarray(counts)
    if arr.ndim != 1:
        raise ValueError("a table is one-dimensional")
    return zlib.adler32(arr.astype(">i2").tobytes()) & 0xFFFFFFFF


def checksum_bytes(raw: bytes) -> int:
    """Adler-32 of raw DB bytes (what the PLC sums)."""
    return zlib.adler32(bytes(raw)) & 0xFFFFFFFF


@dataclass(frozen=True)
class StatusBlock:
    """The decoded status DB."""

    state: State
    fault: Fault
    command_ack: int
    command_result: CommandResult
    cycle_count: int
    run_id: int
    sample_index: int
    run_samples: int
    checksum1: int
    checksum2: int
    checksum_length: int
    flags: StatusFlags
    cpu_mode_word: int
    out1: int
    out2: int
    valve_mask: int
    table_length: int
    heartbeat_seen: int
    overruns: int = 0
    program_version: int = PROGRAM_VERSION
    magic: int = PROGRAM_MAGIC

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.flags & StatusFlags.WATCHDOG_TRIPPED)

    @property
    def estop_active(self) -> bool:
        return bool(self.flags & StatusFlags.ESTOP_ACTIVE)

    @property
    def chain_open(self) -> bool:
        return bool(self.flags & StatusFlags.CHAIN_OPEN)

    @property
    def enable(self) -> bool:
        return bool(self.flags & StatusFlags.ENABLE)

    @property
    def outputs_zero(self) -> bool:
        return self.out1 == 0 and self.out2 == 0


def _enum(cls, value):
    try:
        return cls(value)
    except ValueError:
        return value  # an unknown code is kept as its number; callers print it


def decode_status(raw: bytes) -> StatusBlock:
    if len(raw) < STATUS_SIZE:
        raise ValueError(f"status DB read returned {len(raw)} bytes, expected {STATUS_SIZE}")
    v = struct.unpack_from(_STATUS_FMT, raw, 0)
    return StatusBlock(
        state=_enum(State, v[0]),
        fault=_enum(Fault, v[1]),
        command_ack=v[2],
        command_result=_enum(CommandResult, v[3]),
        cycle_count=v[4],
        run_id=v[5],
        sample_index=v[6],
        run_samples=v[7],
        checksum1=v[8],
        checksum2=v[9],
        checksum_length=v[10],
        flags=StatusFlags(v[11] & 0x3F),
        cpu_mode_word=v[12],
        out1=v[13],
        out2=v[14],
        valve_mask=v[15],
        table_length=v[16],
        heartbeat_seen=v[17],
        overruns=v[18],
        program_version=v[19],
        magic=v[20],
    )


def wrap_dint(x: int) -> int:
    """A counter as the PLC's DINT holds it: wraps at 2**31 like SCL's ``+``."""
    return (int(x) + 2**31) % 2**32 - 2**31


def encode_status(s: StatusBlock) -> bytes:
    return struct.pack(
        _STATUS_FMT,
        int(s.state), int(s.fault), s.command_ack, int(s.command_result), wrap_dint(s.cycle_count),
        wrap_dint(s.run_id), s.sample_index, s.run_samples, s.checksum1, s.checksum2, s.checksum_length, int(s.flags),
        s.cpu_mode_word, s.out1, s.out2, s.valve_mask, s.table_length, s.heartbeat_seen,
        s.overruns, s.program_version, s.magic,
    )


def next_seq(seq: int) -> int:
    """The next command sequence number: 1..32767, never 0 (0 = nothing issued yet)."""
    return seq % 32767 + 1


def export_name(run_id: int) -> str:
    """File name of the emulated VIBXPERT export of a run."""
    return f"run_{run_id:06d}.txt"


def measurement_id(run_id: int) -> str:
    """The export header's ``Measurement ID`` for a run."""
    return f"{run_id:06d}"
