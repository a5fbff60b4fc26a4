"""Is this PLC running the EHES rig program? Read-only checks, before anything is written.

On a plant network a wrong address can point at another machine's PLC. The
client therefore writes nothing, not even a heartbeat, until the checks here
pass (docs/plc-interface.md, "Host side"):

1. DB100, DB101 and DB102 exist with exactly the sizes of ``interface``: the
   last byte of each can be read and the byte after it cannot;
2. DB102 carries the program signature, ``PROGRAM_MAGIC`` and
   ``PROGRAM_VERSION`` (``signature_problem``);
3. the program runs: the CPU is not in STOP and DB102's OB35 cycle counter
   moves (``running_problem``). Any S7 server can hold the right sizes and
   bytes (a "mimic"); only a cycling program advances the counter.

Every function here only reads. A link failure is raised as it is (the link
is down, nothing is known about the program); any other refusal of a read is
an answer: the DB is not what this program declares.
"""

from __future__ import annotations

import struct
import time

from snap7.error import S7ConnectionError, S7Error, S7TimeoutError

from rig.plc import interface as I

LINK_ERRORS = (S7ConnectionError, S7TimeoutError, OSError, ConnectionError)
DB_NAMES = {I.DB_CONTROL: "control", I.DB_WAVEFORM: "waveform", I.DB_STATUS: "status"}
SIGNATURE_START = I.ST_PROGRAM_VERSION
SIGNATURE_SIZE = 6  # INT version + DWORD magic
assert I.ST_MAGIC == SIGNATURE_START + 2


def _readable(cli, db: int, start: int) -> bool:
    try:
        cli.db_read(db, start, 1)
    except LINK_ERRORS:
        raise
    except (S7Error, RuntimeError, ValueError):
        return False
    return True


def size_problem(cli, db: int, size: int) -> str | None:
    name = f"DB{db} ({DB_NAMES.get(db, 'data')} DB)"
    if not _readable(cli, db, size - 1):
        return f"{name} is missing or shorter than the {size} bytes this program declares"
    if _readable(cli, db, size):
        return f"{name} is longer than the {size} bytes this program declares"
    return None


def signature_problem(raw: bytes) -> str | None:
    """The reason the 6 signature bytes of DB102 (version INT, magic DWORD) are not this program's."""
    version, magic = struct.unpack(">hI", bytes(raw[:SIGNATURE_SIZE]))
    if magic != I.PROGRAM_MAGIC:
        return (f"DB{I.DB_STATUS} carries no EHES rig program signature (magic {magic:#010x} at byte "
                f"{I.ST_MAGIC}, expected {I.PROGRAM_MAGIC:#010x})")
    if version != I.PROGRAM_VERSION:
        return f"the PLC runs EHES rig program version {version}; this service speaks version {I.PROGRAM_VERSION}"
    return None


def read_signature(cli) -> bytes:
    return bytes(cli.db_read(I.DB_STATUS, SIGNATURE_START, SIGNATURE_SIZE))


def signature_problem_of(cli) -> str | None:
    """Read the signature and judge it; a refused read is a problem, a broken link is raised."""
    try:
        raw = read_signature(cli)
    except LINK_ERRORS:
        raise
    except (S7Error, RuntimeError, ValueError) as err:
        return f"the program signature in DB{I.DB_STATUS} cannot be read: {err}"
    return signature_problem(raw)


def liveness_problem(cli, timeout_s: float = 2.0, poll_s: float = 0.01) -> str | None:
    """None once DB102's OB35 cycle counter has changed, else why the DBs are not a running program.

    Sizes and a signature can be copied by any S7 server; a counter that OB35 advances every
    1 ms cannot be faked by a DB that merely holds the right bytes. Call it with the CPU in RUN.
    ``timeout_s`` is a bound on waiting for a condition, not a speed check.
    """
    def count() -> int:
        return struct.unpack(">i", bytes(cli.db_read(I.DB_STATUS, I.ST_CYCLE_COUNT, 4)))[0]

    try:
        first = count()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            time.sleep(poll_s)
            if count() != first:
                return None
    except LINK_ERRORS:
        raise
    except (S7Error, RuntimeError, ValueError) as err:
        return f"the cycle counter in DB{I.DB_STATUS} cannot be read: {err}"
    return (f"the cycle counter in DB{I.DB_STATUS} (byte {I.ST_CYCLE_COUNT}) stayed at {first} for {timeout_s:g} s "
            "with the CPU in RUN: these DBs only look like the EHES rig program's; no program cycles in them")


def read_mode_byte(cli) -> int:
    """The operating-mode byte of SZL 0x0424 (``CpuMode``'s coding; read it with ``mode_of``)."""
    return int(cli.read_szl(0x0424, 0).Data[7])


def mode_of(byte: int) -> I.CpuMode:
    """RUN, UNKNOWN, or STOP for every other code (older CPUs code STOP as 3, snap7's convention)."""
    if byte == I.CpuMode.RUN:
        return I.CpuMode.RUN
    if byte == I.CpuMode.UNKNOWN:
        return I.CpuMode.UNKNOWN
    return I.CpuMode.STOP


def cpu_in_stop(cli) -> bool | None:
    """True/False from SZL 0x0424 (operating mode), None if the server does not answer that SZL."""
    try:
        mode = mode_of(read_mode_byte(cli))
    except LINK_ERRORS:
        raise
    except (S7Error, RuntimeError, ValueError, IndexError, AttributeError):
        return None
    return None if mode == I.CpuMode.UNKNOWN else mode == I.CpuMode.STOP


def running_problem(cli, timeout_s: float = 2.0) -> str | None:
    """None if the program cycles (the counter moves), else why it cannot be taken as running.

    A CPU in STOP is refused at once: its counter cannot move, so nothing proves whose DBs these
    are. The client re-identifies (reading only) until the CPU is in RUN."""
    if cpu_in_stop(cli):
        return (f"the CPU is in STOP: its program is not cycling, so DB{I.DB_STATUS}'s cycle counter cannot show "
                "that these DBs are the EHES rig program's; put the CPU in RUN")
    return liveness_problem(cli, timeout_s)


def program_problem(cli) -> str | None:
    """None if the PLC behind ``cli`` (a connected snap7 client) runs this program, else the reason."""
    for db in (I.DB_CONTROL, I.DB_WAVEFORM, I.DB_STATUS):
        problem = size_problem(cli, db, I.DB_SIZES[db])
        if problem:
            return problem
    return signature_problem_of(cli)
