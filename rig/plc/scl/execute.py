"""An S7-300 CPU running a checked S7-SCL source, cycle by cycle, compiled once to Python.

``Cpu(text)`` parses, checks (a source ``rig plc check`` refuses is refused here) and compiles
the source (``rig.plc.scl.compile``). The caller owns the clock and the I/O:

- ``set_input_word(256 + 4, raw)`` / ``set_input_byte(0, bits)`` write the input area (I, PI:
  one area here, as the caller refreshes it before every cycle, so the process image and the
  module read the same), ``output_word(256)`` / ``output_byte(4)`` read the output area (Q, PQ).
- ``db[n]`` is DB n as a bytearray laid out as STEP 7 does (the checker's layout); the host
  writes and reads it between cycles, as PUT/GET at the communication checkpoint.
- ``cycle(tick_ms)`` is one 1 ms period: OB100 first after a (re)start, then OB35 (the cyclic
  interrupt), then ``ob1_passes`` whole passes of OB1. OB35 comes first because at each 1 ms
  the interrupt (priority 12) pre-empts OB1 (priority 1); OB1 runs in the time it leaves. OB1
  is never cut by OB35 here (a pass runs whole between two OB35), so the DB103 handshake's
  tolerance of being interrupted mid-pass is not exercised. ``ob1_passes = 0`` starves OB1.
  TIME_TCK (SFC64) returns ``tick_ms`` (the caller gives it modulo 2**31, at its resolution).
- ``interrupt(80)`` / ``interrupt(82)``: a time error or a diagnostic interrupt now; the OB
  runs if the source has it, else the CPU goes to STOP (as a CPU without OB80/OB82 does).
- A runtime error (array index outside its bounds, integer division by zero, an address
  outside a DB or an area) puts the CPU in STOP: every output 0, ``stop_reason`` "file:line:
  message", no further cycles until ``restart()`` (a warm restart: OB100 in the next cycle,
  DBs kept, as they are retentive).
"""

from __future__ import annotations

import math
import re
import struct
import sys
import types
from pathlib import Path

from rig.plc.scl import runtime as R
from rig.plc.scl.check import Checker, Problem
from rig.plc.scl.compile import FMT, Compiled, Compiler, pyname
from rig.plc.scl.parser import parse
from rig.plc.scl.types import ArrayType, Var

IO_BYTES = 1024  # the CPU 314's I/O address space (0..1023)
M_BYTES = 2048
PROGRAM_ERRORS = (R.SclRuntimeError, ZeroDivisionError, struct.error, IndexError, OverflowError, ValueError)


class SclLoadError(Exception):
    """The source does not check clean; ``problems`` as ``rig plc check`` reports them."""

    def __init__(self, filename: str, problems: list[Problem]):
        self.problems = problems
        super().__init__("\n".join(f"{filename}:{p.line}: {p.message}" for p in problems))


def _rbit(buf: bytearray, address: int) -> bool:
    return buf[address >> 3] & (1 << (address & 7)) != 0


def _wbit(buf: bytearray, address: int, value: bool) -> None:
    if value:
        buf[address >> 3] |= 1 << (address & 7)
    else:
        buf[address >> 3] &= 255 ^ (1 << (address & 7))


def _runaway() -> None:
    raise R.SclRuntimeError(f"a loop ran {Cpu.LOOP_LIMIT} times in one OB call: the scan cycle's time is exceeded")


def _namespace() -> dict:
    ns: dict = {"_w16": R.w16, "_w32": R.w32, "_f32": R.f32, "_idiv": R.idiv, "_imod": R.imod, "_fdiv": R.fdiv,
                "_ck": R.check_index, "_limit": R.limit, "_real_to_int": R.real_to_int,
                "_real_to_dint": R.real_to_dint, "_trunc": R.trunc, "_dword_to_real": R.dword_to_real,
                "_real_to_dword": R.real_to_dword, "_shl": R.shl, "_shr": R.shr, "_rol": R.rol, "_ror": R.ror,
                "_pow": lambda a, b: R.f32(math.pow(a, b)), "_rbit": _rbit, "_wbit": _wbit, "_runaway": _runaway}
    for fmt in set(FMT.values()):
        s = struct.Struct(">" + fmt)
        ns["_u" + fmt], ns["_p" + fmt] = s.unpack_from, s.pack_into
    for name in ("SQR", "SQRT", "EXP", "EXPD", "LN", "LOG", "SIN", "COS", "TAN", "ASIN", "ACOS", "ATAN"):
        ns["_real_" + name] = R.real_fn(name)
    return ns


def _pack(buf: bytearray, var: Var, values: list) -> None:
    """A declared initial value into its place (an elementary variable or an array's elements)."""
    t, byte, bit = var.type, var.offset[0], var.offset[1]
    elem, count = (t.elem, len(values)) if isinstance(t, ArrayType) else (t, 1)
    for k, value in enumerate(values[:count] if isinstance(t, ArrayType) else values[:1]):
        if elem == "BOOL":
            _wbit(buf, (byte * 8 + bit) + k, bool(value))
        elif elem in ("BYTE", "CHAR"):
            buf[byte + k] = int(value) & 0xFF
        else:
            fmt = FMT[str(elem)]
            struct.pack_into(">" + fmt, buf, byte + k * struct.calcsize(fmt), value)


def decode(variables: list[Var], raw: bytes | bytearray) -> dict[str, object]:
    """The elementary variables among ``variables`` read from ``raw`` (BOOL as bool, INT/DINT
    signed, bit strings unsigned, REAL float)."""
    out: dict[str, object] = {}
    for v in variables:
        byte, bit = v.offset
        if v.type == "BOOL":
            out[v.name] = raw[byte] & (1 << bit) != 0
        elif v.type in ("BYTE", "CHAR"):
            out[v.name] = raw[byte]
        elif isinstance(v.type, str) and v.type in FMT:
            out[v.name] = struct.unpack_from(">" + FMT[v.type], raw, byte)[0]
    return out


class Cpu:
    LOOP_LIMIT = 100_000  # WHILE/REPEAT iterations per OB call before the cycle counts as overrun

    def __init__(self, text: str, filename: str = "<scl>", *, ob1_passes: int = 1):
        tree = parse(text, filename)
        chk = Checker()
        problems = chk.check(tree)
        if problems:
            raise SclLoadError(filename, problems)
        self.filename = filename
        self.checker = chk
        self.compiled: Compiled = Compiler(chk, filename).program(tree)
        self.ob1_passes = int(ob1_passes)
        self.inputs = bytearray(IO_BYTES)
        self.outputs = bytearray(IO_BYTES)
        self.markers = bytearray(M_BYTES)
        self.db: dict[int, bytearray] = {}
        self._code_name = f"<scl {filename}>"
        ns = _namespace()
        ns.update(_IN=self.inputs, _OUT=self.outputs, _M=self.markers, _cpu=self)
        for name, size in self.compiled.db_sizes.items():
            buf = bytearray(size)
            ns[pyname(name)] = buf
            m = re.fullmatch(r"DB(\d+)", name)
            if m:
                self.db[int(m.group(1))] = buf
        self.tick = 0
        self.loop_iterations = 0
        self._ns = ns
        exec(compile(self.compiled.source, self._code_name, "exec"), ns)  # noqa: S102 - our own generated code
        for name, inits in self.compiled.db_init.items():
            for var, values in inits:
                _pack(ns[pyname(name)], var, values)
        for name in self.compiled.db_begin:
            ns[f"_init_{pyname(name)}"]()
        kinds = self.compiled.blocks
        self._obs = {int(n[2:]): ns[pyname(n)] for n, k in kinds.items() if k == "OB" and n[2:].isdigit()}
        self.mode = "RUN"
        self.stop_reason: str | None = None
        self.cycles = 0
        self._startup_due = True

    @classmethod
    def from_file(cls, path: str | Path, **kw) -> "Cpu":
        p = Path(path)
        return cls(p.read_text(encoding="utf-8"), p.name, **kw)

    # ------------------------------------------------------------------ the caller's side
    def set_input_byte(self, address: int, value: int) -> None:
        self.inputs[address] = value & 0xFF

    def set_input_word(self, address: int, value: int) -> None:
        struct.pack_into(">H", self.inputs, address, value & 0xFFFF)

    def output_byte(self, address: int) -> int:
        return self.outputs[address]

    def output_word(self, address: int) -> int:
        """An output word as an INT (the SM332's counts)."""
        return struct.unpack_from(">h", self.outputs, address)[0]

    def layout(self, db: int) -> list[Var]:
        """DB n's variables (a global DB's fields, an instance DB's parameters and statics) by offset."""
        block = self.checker.blocks[f"DB{db}"]
        return sorted((v for v in self.checker.db_fields(block).values()), key=lambda v: v.offset)

    def fields(self, db: int, raw: bytes | None = None) -> dict[str, object]:
        """The elementary variables of DB n (or of ``raw`` laid out as DB n) by name."""
        return decode(self.layout(db), self.db[db] if raw is None else raw)

    def set_field(self, db: int, name: str, value) -> None:
        """An elementary variable of DB n by name, as a PG's "modify variable" writes it."""
        var = next(v for v in self.layout(db) if v.name.upper() == name.upper())
        _pack(self.db[db], var, [value])

    @property
    def has_ob(self) -> set[int]:
        return set(self._obs)

    # ------------------------------------------------------------------ scheduling
    def cycle(self, tick_ms: int) -> bool:
        """One 1 ms period; False (and nothing runs) in STOP."""
        if self.mode != "RUN":
            return False
        if not self.start(tick_ms):
            return False
        if not self._run(35):
            return False
        for _ in range(self.ob1_passes):
            if not self._run(1):
                return False
        self.cycles += 1
        return True

    def start(self, tick_ms: int) -> bool:
        """OB100 now if a (re)start is due (``cycle`` does it before the first OB35 otherwise)."""
        if self.mode != "RUN":
            return False
        self.tick = int(tick_ms)
        if self._startup_due:
            self._startup_due = False
            return self._run(100)
        return True

    def interrupt(self, ob: int) -> bool:
        """OB80 (time error) or OB82 (diagnostic interrupt) now; STOP if the source has no such OB."""
        if self.mode != "RUN":
            return False
        if ob not in self._obs:
            self._stop(f"OB{ob} is not loaded: the CPU goes to STOP on its event")
            return False
        return self._run(ob)

    def restart(self) -> None:
        """STOP -> RUN (warm restart): OB100 runs at the next cycle; the DBs keep their contents."""
        self.mode = "RUN"
        self.stop_reason = None
        self._startup_due = True

    def stop(self, reason: str = "STOP") -> None:
        """The mode switch to STOP: the outputs go to 0 (the modules' substitute value)."""
        self._stop(reason)

    def _stop(self, reason: str) -> None:
        self.mode = "STOP"
        self.stop_reason = reason
        self.outputs[:] = bytes(len(self.outputs))

    def _run(self, ob: int) -> bool:
        fn = self._obs.get(ob)
        if fn is None:
            return True
        self.loop_iterations = 0
        try:
            fn()
        except PROGRAM_ERRORS as err:
            self._stop(f"{self.filename}:{self._scl_line(sys.exc_info()[2])}: OB{ob}: {self._describe(err)}")
            return False
        return True

    @staticmethod
    def _describe(err: BaseException) -> str:
        if isinstance(err, R.SclRuntimeError):
            return str(err)
        if isinstance(err, ZeroDivisionError):
            return "division by zero"
        if isinstance(err, (struct.error, IndexError)):
            return f"an address outside its DB or area ({err})"
        return f"{type(err).__name__}: {err}"

    def _scl_line(self, tb: types.TracebackType | None) -> int:
        line = 0
        while tb is not None:
            if tb.tb_frame.f_code.co_filename == self._code_name:
                line = self.compiled.line_map[tb.tb_lineno - 1]
            tb = tb.tb_next
        return line
