"""A scan of the SCL source for the STEP 7 V5.x type mismatches a compiler would reject.

This is NOT a compiler. There is no STEP 7 here, so the SCL cannot be
compiled in CI; this scan only catches the classes of mistakes an engineer's
review found in ``rig/plc/s7/ehes_rig.scl`` (issue 18):

- a peripheral input word (PIWn, a WORD) used without ``WORD_TO_INT(...)``;
- a peripheral output word (PQWn) or byte (PQBn) assigned anything but a
  conversion or a bit-string literal (``INT_TO_WORD(...)``, ``W#16#...``);
- a WORD/DWORD/BYTE (variable, typed constant, conversion result or a
  parenthesised bit-string expression) compared with or assigned a plain
  integer literal instead of ``W#16#...``.

Anything else (syntax, other type errors, TIA-only constructs) still needs
STEP 7 V5.x. ``problems(text)`` returns ``"line N: what"`` strings.
"""

from __future__ import annotations

import re

BITSTRING_TYPES = ("BYTE", "WORD", "DWORD")
BITSTRING_FUNCS = ("INT_TO_WORD", "DINT_TO_DWORD", "WORD_TO_DWORD", "BYTE_TO_WORD", "INT_TO_BYTE",
                   "DWORD_TO_WORD", "WORD_TO_BYTE", "SHL", "SHR", "ROL", "ROR")
BITSTRING_LITERAL = re.compile(r"\b(?:B|W|DW)#16#[0-9A-Fa-f_]+")
INT_LITERAL = r"(?<![\w#.])[+-]?\d+\b(?![#.])"
COMPARE = r"(?:<>|<=|>=|=|<|>)"


def strip_comments(text: str) -> str:
    """Comments blanked out, line breaks kept (so line numbers stay right)."""
    text = re.sub(r"\(\*.*?\*\)", lambda m: re.sub(r"[^\n]", " ", m.group(0)), text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def bitstring_names(text: str) -> set[str]:
    """Variables, DB fields and typed constants declared BYTE/WORD/DWORD (or as B#/W#/DW# literals)."""
    names: set[str] = set()
    for decl, typ in re.findall(r"^\s*([A-Za-z_][\w ,]*?)\s*:\s*(\w+)\s*;", text, re.M):
        if typ.upper() in BITSTRING_TYPES:
            names.update(n.strip() for n in decl.split(",") if n.strip())
    for name in re.findall(r"\b([A-Za-z_]\w*)\s*:=\s*(?:B|W|DW)#16#", text):
        if name.isupper():  # CONST NAME := W#16#...; (a typed constant)
            names.add(name)
    return names


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def _is_bitstring_group(text: str, close: int, names: set[str]) -> bool:
    """Is the parenthesised group ending at ``close`` (a ')') a bit-string expression?"""
    depth, i = 0, close
    while i >= 0:
        if text[i] == ")":
            depth += 1
        elif text[i] == "(":
            depth -= 1
            if depth == 0:
                break
        i -= 1
    if i < 0:
        return False
    before = re.search(r"(\w+)\s*$", text[:i])
    if before and before.group(1).upper() in BITSTRING_FUNCS:
        return True
    if before and before.group(1).upper().endswith(("_TO_INT", "_TO_DINT", "_TO_REAL", "ABS")):
        return False
    inner = text[i + 1:close]
    if BITSTRING_LITERAL.search(inner) or re.search(r"\b(?:%s)\s*\(" % "|".join(BITSTRING_FUNCS), inner):
        return bool(re.search(r"\b(?:AND|OR|XOR)\b", inner)) or bool(BITSTRING_LITERAL.fullmatch(inner.strip()))
    return any(re.search(rf"(?<![\w.])(?:DB\d+\.)?{re.escape(n)}\b", inner) for n in names) and bool(
        re.search(r"\b(?:AND|OR|XOR)\b", inner))


def problems(source: str) -> list[str]:
    text = strip_comments(source)
    names = bitstring_names(text)
    out: list[str] = []

    for m in re.finditer(r"\bPIW\d+\b", text):
        if not re.search(r"WORD_TO_INT\s*\(\s*$", text[:m.start()]):
            out.append(f"line {_line(text, m.start())}: {m.group(0)} is a WORD; read it as WORD_TO_INT({m.group(0)})")
    for m in re.finditer(r"\b(PQ[WB]\d+)\s*:=\s*([^;]+);", text):
        rhs = m.group(2).strip()
        ok = rhs.upper().startswith(("INT_TO_WORD(", "INT_TO_BYTE(", "WORD_TO_BYTE(")) or BITSTRING_LITERAL.fullmatch(rhs)
        if not ok and m.group(1).startswith("PQB"):
            ok = rhs in names
        if not ok:
            out.append(f"line {_line(text, m.start())}: {m.group(1)} := {rhs}: a peripheral output is a "
                       f"bit string; write INT_TO_WORD(...) or a W#16#/B#16# literal")

    var = r"(?<![\w.#])(?:DB\d+\.)?(%s)\b" % "|".join(re.escape(n) for n in sorted(names)) if names else None
    if var:
        for m in re.finditer(var + r"\s*:=\s*(" + INT_LITERAL + r")\s*;", text):
            out.append(f"line {_line(text, m.start())}: {m.group(1)} is a bit string; assign W#16#... not {m.group(2)}")
        for m in re.finditer(var + r"\s*" + COMPARE + r"\s*" + INT_LITERAL, text):
            out.append(f"line {_line(text, m.start())}: {m.group(0).strip()}: compare a bit string with W#16#...")
        for m in re.finditer(INT_LITERAL + r"\s*" + COMPARE + r"\s*" + var, text):
            out.append(f"line {_line(text, m.start())}: {m.group(0).strip()}: compare a bit string with W#16#...")
    for m in re.finditer(r"\)\s*(" + COMPARE + r")\s*(" + INT_LITERAL + ")", text):
        if _is_bitstring_group(text, m.start(), names):
            out.append(f"line {_line(text, m.start())}: a bit-string expression {m.group(1)} {m.group(2)}: "
                       f"compare with W#16#...")
    return sorted(set(out), key=lambda s: int(s.split()[1].rstrip(":")))
