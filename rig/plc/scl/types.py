"""S7-SCL (STEP 7 V5.x) data types: the implicit conversions, the S7 memory layout, the standard
functions and the addresses.

Elementary types are their upper-case names (``"INT"``); arrays, structs and FB instances are
the dataclasses below. STEP 7 V5.x converts implicitly only upwards within one class, BOOL ->
BYTE -> WORD -> DWORD and INT -> DINT -> REAL (the "class A" conversions); everything else needs
a conversion function.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

BITS = ("BOOL", "BYTE", "WORD", "DWORD")
NUMS = ("INT", "DINT", "REAL")
INTS = ("INT", "DINT")
ELEMENTARY = BITS + NUMS + ("CHAR", "TIME", "S5TIME", "DATE", "TOD", "DT", "STRING", "ANY", "POINTER",
                            "BLOCK_DB", "BLOCK_FB", "BLOCK_FC", "TIMER", "COUNTER")
ALIASES = {"TIME_OF_DAY": "TOD", "DATE_AND_TIME": "DT"}
INT_RANGE = {"INT": (-32768, 32767), "DINT": (-2**31, 2**31 - 1)}


@dataclass(frozen=True)
class ArrayType:
    elem: object
    dims: tuple[tuple[int, int], ...]


@dataclass
class Var:
    name: str
    type: object
    section: str  # VAR, VAR_INPUT, VAR_OUTPUT, VAR_IN_OUT, VAR_TEMP, CONST, FIELD
    line: int
    value: object = None  # a CONST's value
    offset: tuple[int, int] = (0, 0)  # (byte, bit) in its block or struct


@dataclass
class StructType:
    fields: dict[str, Var] = field(default_factory=dict)
    size: int = 0


@dataclass(frozen=True)
class FbInstance:
    fb: str  # the FB's name, upper case


def type_name(t: object) -> str:
    if isinstance(t, str):
        return t
    if isinstance(t, ArrayType):
        dims = ", ".join(f"{lo}..{hi}" for lo, hi in t.dims)
        return f"ARRAY[{dims}] OF {type_name(t.elem)}"
    if isinstance(t, StructType):
        return "STRUCT"
    if isinstance(t, FbInstance):
        return t.fb
    return str(t)


def implicit(src: object, dst: object) -> bool:
    """Does STEP 7 V5.x convert ``src`` to ``dst`` without a conversion function?"""
    if src == dst or dst == "ANY":
        return True
    for order in (BITS, NUMS):
        if src in order and dst in order:
            return order.index(src) <= order.index(dst)
    if src == "CHAR" and dst == "STRING":
        return True
    return False


def wider(a: str, b: str) -> str | None:
    """The type both convert to implicitly (the wider of the two), or None."""
    if implicit(a, b):
        return b
    if implicit(b, a):
        return a
    return None


# ------------------------------------------------------------------ layout (bytes, as the S7 stores it)
def _size_align(t: object) -> tuple[int, int]:
    """(size in bytes, 1 or 2 = byte or word alignment) of a non-BOOL type."""
    if t in ("BYTE", "CHAR"):
        return 1, 1
    if t in ("INT", "WORD", "S5TIME", "DATE", "BLOCK_DB", "BLOCK_FB", "BLOCK_FC", "TIMER", "COUNTER"):
        return 2, 2
    if t in ("DINT", "DWORD", "REAL", "TIME", "TOD"):
        return 4, 2
    if t == "DT":
        return 8, 2
    if t == "POINTER":
        return 6, 2
    if t == "ANY":
        return 10, 2
    if isinstance(t, str) and t.startswith("STRING"):
        n = int(t[7:-1]) if "[" in t else 254
        return n + 2 + (n % 2), 2
    if isinstance(t, StructType):
        return t.size, 2
    if isinstance(t, ArrayType):
        count = 1
        for lo, hi in t.dims:
            count *= hi - lo + 1
        if t.elem == "BOOL":
            size = (count + 7) // 8
        else:
            esize, _ = _size_align(t.elem)
            size = count * esize
        return size + size % 2, 2
    raise ValueError(f"no layout for {type_name(t)}")


def layout(variables: list[Var], instance_of=None) -> int:
    """Give each variable its (byte, bit) offset in order; the size, padded to a word. An FB
    instance is laid out by ``instance_of(fb_name)`` (its own size)."""
    byte, bit = 0, 0
    for v in variables:
        if v.type == "BOOL":
            v.offset = (byte, bit)
            bit += 1
            if bit == 8:
                byte, bit = byte + 1, 0
            continue
        if bit:
            byte, bit = byte + 1, 0
        if isinstance(v.type, FbInstance):
            size, align = (instance_of(v.type.fb) if instance_of else 0), 2
        else:
            size, align = _size_align(v.type)
        if align == 2 and byte % 2:
            byte += 1
        v.offset = (byte, 0)
        byte += size
    if bit:
        byte += 1
    return byte + byte % 2


# ------------------------------------------------------------------ addresses
ADDRESS = re.compile(r"(?P<area>PI|PQ|I|Q|M)(?P<size>[XBWD]?)(?P<byte>\d+)(?:\.(?P<bit>\d+))?$", re.I)
DB_ADDRESS = re.compile(r"DB(?P<size>[XBWD])(?P<byte>\d+)(?:\.(?P<bit>\d+))?$", re.I)
SIZE_TYPE = {"X": "BOOL", "": "BOOL", "B": "BYTE", "W": "WORD", "D": "DWORD"}
SIZE_BYTES = {"X": 1, "": 1, "B": 1, "W": 2, "D": 4}


# ------------------------------------------------------------------ standard functions
# conversions STEP 7 V5.x has (the implicit ones, class A, may also be called)
CONVERSIONS = """
BOOL_TO_BYTE BOOL_TO_WORD BOOL_TO_DWORD BYTE_TO_WORD BYTE_TO_DWORD WORD_TO_DWORD
BYTE_TO_BOOL WORD_TO_BOOL DWORD_TO_BOOL WORD_TO_BYTE DWORD_TO_BYTE DWORD_TO_WORD
BYTE_TO_CHAR CHAR_TO_BYTE CHAR_TO_INT INT_TO_CHAR
INT_TO_DINT INT_TO_REAL DINT_TO_REAL DINT_TO_INT REAL_TO_INT REAL_TO_DINT
INT_TO_WORD WORD_TO_INT DINT_TO_DWORD DWORD_TO_DINT DWORD_TO_REAL REAL_TO_DWORD
DINT_TO_TIME TIME_TO_DINT DINT_TO_TOD TOD_TO_DINT DINT_TO_DATE DATE_TO_DINT
WORD_TO_BLOCK_DB BLOCK_DB_TO_WORD
""".split()
MATH_REAL = ("SQR", "SQRT", "EXP", "EXPD", "LN", "LOG", "SIN", "COS", "TAN", "ASIN", "ACOS", "ATAN")
SHIFTS = ("SHL", "SHR", "ROL", "ROR")

# system functions this source may call, with the symbol STEP 7's standard library gives them
SFCS = {"TIME_TCK": ("SFC64", "TIME")}


def conversion(name: str) -> tuple[str, str] | None:
    """(argument type, result type) of a conversion function, or None."""
    if name not in CONVERSIONS:
        return None
    src, dst = name.split("_TO_", 1)
    return ALIASES.get(src, src), ALIASES.get(dst, dst)


def standard_function(name: str) -> bool:
    return (name in CONVERSIONS or name in MATH_REAL or name in SHIFTS or name in SFCS
            or name in ("ABS", "ROUND", "TRUNC", "LIMIT", "MIN", "MAX", "SEL")
            or bool(re.fullmatch(r"SFC\d+", name)))
