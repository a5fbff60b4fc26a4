"""What the S7 CPU does with values, as the generated code of ``rig.plc.scl.compile`` calls it.

INT and DINT are Python ints kept inside 16/32-bit two's complement (every arithmetic result is
wrapped, as +I/+D/*I/*D leave the low word or double word in the accumulator); BYTE, WORD and
DWORD are unsigned ints; REAL is a Python float rounded to IEEE single after every operation;
BOOL is a Python bool; TIME is a DINT of milliseconds.
"""

from __future__ import annotations

import math
import struct


class SclRuntimeError(Exception):
    """An error the CPU would stop on (OB121/OB122 are not loaded): an array index outside its
    bounds, an integer division by zero, an address outside a DB or an area."""


_F = struct.Struct(">f")
_FI = struct.Struct(">I")


def w16(x: int) -> int:
    return ((x + 0x8000) & 0xFFFF) - 0x8000


def w32(x: int) -> int:
    return ((x + 0x80000000) & 0xFFFFFFFF) - 0x80000000


def f32(x: float) -> float:
    """A float rounded to IEEE single (overflow to +-inf, as the FPU of the CPU gives)."""
    try:
        return _F.unpack(_F.pack(x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


def idiv(a: int, b: int) -> int:
    """Integer division truncating toward zero (/I, /D)."""
    if b == 0:
        raise SclRuntimeError("integer division by zero")
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


def imod(a: int, b: int) -> int:
    """MOD as the CPU's MOD: the remainder of the truncating division (the dividend's sign)."""
    return a - idiv(a, b) * b


def fdiv(a: float, b: float) -> float:
    if b == 0:
        if a == 0 or math.isnan(a):
            return math.nan
        return math.copysign(math.inf, a) * (math.copysign(1.0, b))
    return f32(a / b)


def check_index(i: int, lo: int, hi: int, what: str) -> int:
    if lo <= i <= hi:
        return i
    raise SclRuntimeError(f"array index {i} outside {lo}..{hi} ({what})")


def _to_integer(x: float, lo: int, hi: int, name: str, mode: str) -> int:
    if math.isnan(x) or math.isinf(x):
        raise SclRuntimeError(f"{name}({x}): not a number")
    n = round(x) if mode == "round" else math.trunc(x)  # round(): half to even, as RND
    if not lo <= n <= hi:
        raise SclRuntimeError(f"{name}({x}) = {n}: outside {lo}..{hi}")
    return n


def real_to_int(x: float) -> int:
    return _to_integer(x, -32768, 32767, "REAL_TO_INT", "round")


def real_to_dint(x: float) -> int:
    return _to_integer(x, -2**31, 2**31 - 1, "REAL_TO_DINT", "round")


def trunc(x: float) -> int:
    return _to_integer(x, -2**31, 2**31 - 1, "TRUNC", "trunc")


def dword_to_real(x: int) -> float:
    return _F.unpack(_FI.pack(x & 0xFFFFFFFF))[0]


def real_to_dword(x: float) -> int:
    return _FI.unpack(_F.pack(x))[0]


def shl(x: int, n: int, width: int) -> int:
    n &= 0xFF  # SLW/SLD take the shift count from the low byte
    return (x << n) & ((1 << width) - 1) if n < width else 0


def shr(x: int, n: int, width: int) -> int:
    n &= 0xFF
    return x >> n if n < width else 0


def rol(x: int, n: int, width: int) -> int:
    n = (n & 0xFF) % width
    mask = (1 << width) - 1
    return ((x << n) | (x >> (width - n))) & mask


def ror(x: int, n: int, width: int) -> int:
    return rol(x, width - ((n & 0xFF) % width), width)


def limit(mn, x, mx):
    return mn if x < mn else mx if x > mx else x


def real_fn(name: str):
    fn = {"SQRT": math.sqrt, "EXP": math.exp, "LN": math.log, "LOG": math.log10, "SIN": math.sin,
          "COS": math.cos, "TAN": math.tan, "ASIN": math.asin, "ACOS": math.acos, "ATAN": math.atan,
          "EXPD": lambda x: 10.0 ** x, "SQR": lambda x: x * x}[name]

    def call(x: float) -> float:
        try:
            return f32(fn(x))
        except (ValueError, OverflowError):
            return math.nan if name not in ("EXP", "EXPD", "SQR") else math.inf
    return call
