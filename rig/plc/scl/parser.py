"""The S7-SCL parser: source text to a lark tree (grammar in ``scl.lark``, LALR(1)).

A syntax error is an ``SclSyntaxError`` carrying file, line, column and what STEP 7 expects
there; a construct left open (an IF without END_IF, ...) is named with the line it opened on.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import lark

GRAMMAR = Path(__file__).with_name("scl.lark")

# construct keyword -> the keyword that closes it
CLOSERS = {"IF": "END_IF", "CASE": "END_CASE", "FOR": "END_FOR", "WHILE": "END_WHILE", "REPEAT": "END_REPEAT"}
_OPENERS = {v: k for k, v in CLOSERS.items()}

# how a terminal is named in a message (terminals not listed: their keyword or their text)
_TERMINAL_TEXT = {
    "IDENT": "a name", "SYMBOL": 'a "symbol"', "STRING": "a 'string'", "ABSADDR": "an address",
    "DBADDR": "a DB address (DBX/DBB/DBW/DBD)", "INT": "an integer", "BASED_INT": "an integer",
    "REAL": "a REAL", "DINT_LIT": "an L# literal", "BIT_LIT": "a B#/W#/DW# literal",
    "TIME_LIT": "a T# literal", "S5TIME_LIT": "an S5T# literal", "DATE_LIT": "a D# literal",
    "TOD_LIT": "a TOD# literal", "_SEMI": "';'", "_ASSIGN": "':='", "_RANGE": "'..'", "$END": "the end of the file",
}


@dataclass(frozen=True)
class SclSyntaxError(Exception):
    file: str
    line: int
    column: int
    message: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}: {self.message}"


@functools.lru_cache(maxsize=1)
def _parser() -> lark.Lark:
    return lark.Lark(GRAMMAR.read_text(encoding="utf-8"), parser="lalr", propagate_positions=True,
                     maybe_placeholders=False)


def parse(text: str, filename: str = "<scl>") -> lark.Tree:
    """The parse tree of ``text``; ``SclSyntaxError`` at the first place STEP 7 would stop."""
    try:
        return _parser().parse(text)
    except lark.exceptions.UnexpectedInput as err:
        raise _syntax_error(err, text, filename) from None


def mask(text: str) -> str:
    """``text`` with comments, strings and { } attributes blanked (line breaks kept)."""
    blank = lambda m: re.sub(r"[^\n]", " ", m.group(0))  # noqa: E731
    return re.sub(r"\(\*.*?\*\)|//[^\n]*|'(?:[^'$\n]|\$.)*'|\"[^\"\n]*\"|\{[^}]*\}", blank, text, flags=re.S)


def open_constructs(text: str, end: int) -> list[tuple[str, int]]:
    """The IF/CASE/FOR/WHILE/REPEAT still open at offset ``end``: (keyword, line), innermost last."""
    stack: list[tuple[str, int]] = []
    masked = mask(text[:end])
    for m in re.finditer(r"(?<![\w#.])(END_IF|END_CASE|END_FOR|END_WHILE|END_REPEAT|IF|CASE|FOR|WHILE|REPEAT)(?!\w)",
                         masked, re.I):
        word = m.group(1).upper()
        if word in CLOSERS:
            stack.append((word, masked.count("\n", 0, m.start()) + 1))
        elif stack and stack[-1][0] == _OPENERS[word]:
            stack.pop()
    return stack


_CONTINUES = {"IF": ("END_IF", "ELSIF", "ELSE"), "CASE": ("END_CASE", "ELSE"), "FOR": ("END_FOR",),
              "WHILE": ("END_WHILE",), "REPEAT": ("END_REPEAT", "UNTIL")}


def unclosed_by_indentation(text: str, word: str, end: int) -> int | None:
    """The first line before offset ``end`` opening ``word`` whose block, judged by its indentation,
    ends without its closer (the next line indented no deeper does not start with END_x, ELSIF,
    ELSE or UNTIL, which continue it); None if the indentation shows none. A hint for the reader: STEP 7 itself only
    sees where the construct should have been closed at the latest."""
    lines = mask(text[:end]).split("\n")
    for i, line in enumerate(lines):
        m = re.match(rf"(\s*){word}\b", line, re.I)
        if not m or re.search(rf"\b{CLOSERS[word]}\b", line, re.I):
            continue
        indent = len(m.group(1).expandtabs())
        for later in lines[i + 1:]:
            body = later.strip()
            if not body:
                continue
            if len(later) - len(later.lstrip()) <= indent:
                if re.match(rf"{CLOSERS[word]}\b", body, re.I):
                    break
                if not re.match(r"(%s)\b" % "|".join(_CONTINUES[word]), body, re.I):
                    return i + 1
    return None


def _describe(name: str) -> str:
    if name in _TERMINAL_TEXT:
        return _TERMINAL_TEXT[name]
    try:
        pattern = _parser().get_terminal(name).pattern
    except KeyError:
        return name
    if isinstance(pattern, lark.lexer.PatternStr):
        value = pattern.value
        return value.upper() if value[:1].isalpha() else f"'{value}'"
    return name


def _token_text(token: lark.Token) -> str:
    if token.type == "$END":
        return "the end of the file"
    return f"'{token}'"


def _expects(expected: set[str]) -> str:
    names = set(expected)
    closers = sorted(n for n in names if n.startswith("END_"))
    if "IDENT" in names and "IF" in names:  # a statement may start here
        names -= {"IDENT", "SYMBOL", "ABSADDR", "IF", "CASE", "FOR", "WHILE", "REPEAT", "EXIT", "CONTINUE", "RETURN",
                  "_SEMI"}
        rest = sorted(_describe(n) for n in names if not n.startswith("END_"))
        return "; ".join(["a statement"] + [_describe(n) for n in closers] + rest)
    if {"INT", "IDENT", "LPAR"} <= names:  # an operand may start here
        return "an expression"
    texts = sorted({_describe(n) for n in names}, key=lambda s: (not s.startswith("'"), s))
    if len(texts) > 8:
        texts = texts[:8] + ["..."]
    return " or ".join(texts)


def _syntax_error(err: lark.exceptions.UnexpectedInput, text: str, filename: str) -> SclSyntaxError:
    line, column = getattr(err, "line", 0) or 0, getattr(err, "column", 0) or 0
    if isinstance(err, lark.exceptions.UnexpectedCharacters):
        pos = err.pos_in_stream or 0
        ch = text[pos] if pos < len(text) else ""
        what = "a { } attribute list is allowed only before a block, in a block's header or after a " \
               "variable's name (STEP 7 does not read { } as a comment)" if ch == "{" else \
               f"'{ch}' is no S7-SCL token here"
        return SclSyntaxError(filename, line, column, what)
    token = getattr(err, "token", None)
    expected = set(getattr(err, "expected", ()) or ())
    if token is None or token.type == "$END":
        line, column = text.count("\n") + 1, len(text) - text.rfind("\n")
        offset = len(text)
    else:
        offset = token.start_pos if token.start_pos is not None else len(text)
    got = _token_text(token) if token is not None else "the end of the file"
    if token is not None and token == "{":
        return SclSyntaxError(filename, line, column, "a { } attribute list is allowed only before a block, in a "
                              "block's header or after a variable's name (STEP 7 does not read { } as a comment)")
    for word, opened in reversed(open_constructs(text, offset)):
        closer = CLOSERS[word]
        if word == "REPEAT" and "UNTIL" in expected:
            closer, expected = "UNTIL ... END_REPEAT", expected | {closer}
        if CLOSERS[word] in expected:
            hint = unclosed_by_indentation(text, word, offset)
            where = f"the {word} of line {opened} is not closed"
            if hint is not None and hint != opened:
                where += f" (by the indentation, the {word} of line {hint} lacks its {closer})"
            return SclSyntaxError(filename, line, column, f"{got}: STEP 7 expects {closer} here: {where}")
    if "_SEMI" in expected and "IDENT" not in expected:  # the statement before has no ';'
        before = mask(text[:offset]).rstrip()
        prev_line = before.count("\n") + 1
        return SclSyntaxError(filename, prev_line, len(before) - before.rfind("\n"),
                              f"STEP 7 expects ';' at the end of line {prev_line} (before {got})")
    return SclSyntaxError(filename, line, column, f"{got}: STEP 7 expects {_expects(expected)}")
