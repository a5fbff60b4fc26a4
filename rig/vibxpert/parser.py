"""Parse a VIBXPERT II time-waveform export into an ExportRecord (spec measurements.md).

The rules, and every error, are listed in docs/vibxpert.md. In short: decode
strictly (UTF-8 with or without BOM, else Windows-1252), read the
``key;value[;unit]`` header up to ``[Data]``, then one column-title line and
rows of ``time;value`` or ``value``. Anything that would need a guess is an
ExportFormatError naming the file, the line and what is wrong.

Speed: the numeric block is checked and converted as a whole (byte-level
character and separator checks, then one ``numpy.loadtxt`` call on the block).
Only when that fails does a per-line scan run, to name the exact bad line.
"""

from __future__ import annotations

import io
import math
import os
import re
from pathlib import Path

import numpy as np

from rig.vibxpert.errors import ExportFormatError
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.units import QUANTITIES, UNITS, unit_info, units_of

__all__ = ["ExportFormatError", "parse_export", "decode_export", "TIME_TOLERANCE"]

TIME_TOLERANCE = 1e-3  # a time column must agree with the sample rate within 0.1 %

_BOM = b"\xef\xbb\xbf"
# One number in the header or the data, after the file's decimal separator became '.'.
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_NOT_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
# Bytes a numeric block may hold; anything else is named by the per-line scan.
_DATA_BYTES = b"0123456789.,eE+-; \t\r\n"
_BRACKET_UNIT = re.compile(r"\[([^\]]*)\]")

_SEMICOLON, _NEWLINE = ord(";"), ord("\n")


def _err(source: str, line: int | None, message: str) -> ExportFormatError:
    return ExportFormatError(source, line, message)


# --------------------------------------------------------------------------- decoding


def decode_export(raw: bytes, source: str = "<memory>") -> tuple[str, str]:
    """(text, encoding) of an export's bytes: UTF-8 (BOM optional) if valid, else Windows-1252.

    ``encoding`` is "utf-8", "utf-8-sig", or "cp1252 (line N is not valid UTF-8)".
    """
    nul = raw.find(b"\x00")
    if nul >= 0:
        raise _err(
            source,
            raw.count(b"\n", 0, nul) + 1,
            "NUL byte in the file: this is not a text export (UTF-16 is not supported; "
            "save as UTF-8 or Windows-1252)",
        )
    if raw.startswith(_BOM):
        try:
            return raw[len(_BOM) :].decode("utf-8"), "utf-8-sig"
        except UnicodeDecodeError as e:
            pos = e.start + len(_BOM)
            raise _err(
                source,
                raw.count(b"\n", 0, pos) + 1,
                f"the file starts with a UTF-8 byte-order mark but byte 0x{raw[pos]:02X} is not valid UTF-8",
            ) from None
    try:
        return raw.decode("utf-8"), "utf-8"
    except UnicodeDecodeError as e:
        not_utf8 = raw.count(b"\n", 0, e.start) + 1
    try:
        return raw.decode("cp1252"), f"cp1252 (line {not_utf8} is not valid UTF-8)"
    except UnicodeDecodeError as e:
        raise _err(
            source,
            raw.count(b"\n", 0, e.start) + 1,
            f"byte 0x{raw[e.start]:02X} is neither valid UTF-8 nor Windows-1252 text",
        ) from None


def _read_source(src, source: str | None) -> tuple[bytes, str]:
    if isinstance(src, (bytes, bytearray, memoryview)):
        return bytes(src), source or "<memory>"
    if isinstance(src, (str, os.PathLike)):
        path = Path(src)
        name = source or str(path)
        try:
            return path.read_bytes(), name
        except OSError as e:
            raise _err(name, None, f"cannot read the file: {e.strerror or e}") from None
    raise TypeError(f"parse_export takes a path or bytes, not {type(src).__name__}")


# --------------------------------------------------------------------------- header


def _norm_key(key: str) -> str:
    return " ".join(key.lower().split())


def _fields(rest: str) -> list[str]:
    """Fields after the key, surrounding blanks removed, trailing empty fields dropped."""
    out = [f.strip() for f in rest.split(";")]
    while out and out[-1] == "":
        out.pop()
    return out


class _HeaderNumber:
    """A number from the header, with the decimal separator it was written with."""

    def __init__(self, text: str, line: int, what: str, source: str):
        s = text.strip()
        seps = {c for c in s if c in ".,"}
        if len(seps) > 1 or s.count(",") + s.count(".") > 1:
            raise _err(source, line, f"{what} {text!r} is not a number (one decimal separator at most)")
        self.sep = seps.pop() if seps else None
        norm = s.replace(",", ".")
        if _NOT_FINITE.fullmatch(norm):
            raise _err(source, line, f"{what} {text!r} is not a finite number")
        if not _NUMBER.fullmatch(norm):
            raise _err(source, line, f"{what} {text!r} is not a number")
        self.value = float(norm)
        if not math.isfinite(self.value):
            raise _err(source, line, f"{what} {text!r} is out of range")
        self.line = line
        self.text = s


def _split_line(text: str, start: int) -> tuple[str, int, bool]:
    """(line without its terminator, start of the next line, whether it had a terminator)."""
    end = text.find("\n", start)
    if end < 0:
        line = text[start:]
        if line.endswith("\r"):  # a lone CR at the end of the file ends the last line
            return line[:-1], len(text), True
        return line, len(text), False
    line = text[start:end]
    if line.endswith("\r"):
        line = line[:-1]
    return line, end + 1, True


def _looks_numeric(s: str) -> bool:
    s = s.strip().replace(",", ".")
    return bool(s) and (_NUMBER.fullmatch(s) is not None or _NOT_FINITE.fullmatch(s) is not None)


# --------------------------------------------------------------------------- the parser


def parse_export(src, source: str | None = None) -> ExportRecord:
    """Parse one export from a path or from its bytes.

    ``source`` names the input in errors and in ``record.source`` (default:
    the path, or ``"<memory>"`` for bytes). Raises ExportFormatError, and only
    that, for any bad input.
    """
    raw, name = _read_source(src, source)
    text, encoding = decode_export(raw, name)
    return _Parser(text, name, encoding).parse()


class _Parser:
    def __init__(self, text: str, source: str, encoding: str = "utf-8"):
        self.text = text
        self.source = source
        self.encoding = encoding

    def fail(self, line: int | None, message: str) -> ExportFormatError:
        return _err(self.source, line, message)

    # ---- header
    def parse(self) -> ExportRecord:
        text = self.text
        if not text.strip():
            raise self.fail(1, "the file is empty")
        pos, lineno = 0, 0
        metadata: dict[str, str] = {}
        seen: dict[str, int] = {}
        fields: dict[str, tuple[int, list[str]]] = {}
        data_line = None
        while pos < len(text):
            line, pos, _ = _split_line(text, pos)
            lineno += 1
            self._check_cr(line, lineno)
            s = line.strip()
            if not s:
                continue
            if s.lower() == "[data]":
                data_line = lineno
                break
            if ";" not in s:
                if s.startswith("["):
                    raise self.fail(lineno, f"section {s!r} before [Data]; the header holds only key;value lines")
                raise self.fail(lineno, f"header line {s!r} is not key;value (no ';')")
            key, rest = s.split(";", 1)
            key = key.strip()
            if not key:
                raise self.fail(lineno, "header line has an empty key")
            if _looks_numeric(key):
                raise self.fail(lineno, f"data row {s!r} before the [Data] line (is [Data] missing?)")
            k = _norm_key(key)
            if k in seen:
                raise self.fail(lineno, f"header key {key!r} appears twice (lines {seen[k]} and {lineno})")
            seen[k] = lineno
            metadata[key] = rest.strip()
            fields[k] = (lineno, _fields(rest))
        if data_line is None:
            raise self.fail(lineno, "no [Data] line: the file is truncated or is not a VIBXPERT export")

        header = self._interpret(fields, data_line)
        values, n_rows = self._data(pos, data_line, header)
        samples = header["samples"]
        if samples is not None and samples[0] != n_rows:
            raise self.fail(
                samples[1],
                f"Samples says {samples[0]} but the data block has {n_rows} rows"
                + ("; the file may be truncated" if n_rows < samples[0] else ""),
            )
        si = values * header["scale"]
        si.flags.writeable = False
        return ExportRecord(
            quantity=header["quantity"],
            unit=header["unit"],
            sample_rate_hz=header["rate"],
            values=si,
            trigger_delay_s=header["delay"],
            metadata=metadata,
            source=self.source,
        )

    def _check_cr(self, line: str, lineno: int) -> None:
        if "\r" in line:
            raise self.fail(lineno, "carriage return inside the line: line endings must be CRLF or LF")

    def _interpret(self, fields: dict[str, tuple[int, list[str]]], data_line: int) -> dict:
        def required(key: str, label: str) -> tuple[int, list[str]]:
            if key not in fields:
                raise self.fail(data_line, f"the header (before [Data]) has no {label!r} line, which is required")
            ln, f = fields[key]
            if not f or not f[0]:
                raise self.fail(ln, f"{label!r} has no value")
            return ln, f

        def no_extra(ln: int, f: list[str], n: int, label: str) -> None:
            if len(f) > n:
                raise self.fail(ln, f"{label!r} has unexpected extra field(s) {';'.join(f[n:])!r}")

        numbers: list[_HeaderNumber] = []

        # Quantity and unit
        ln_q, fq = required("quantity", "Quantity")
        no_extra(ln_q, fq, 1, "Quantity")
        quantity = fq[0].lower()
        if quantity not in QUANTITIES:
            raise self.fail(ln_q, f"Quantity {fq[0]!r} is not one of Acceleration, Velocity, Displacement")
        ln_u, fu = required("unit", "Unit")
        no_extra(ln_u, fu, 1, "Unit")
        unit = fu[0]
        info = unit_info(unit)
        if info is None:
            hint = ""
            if self.encoding.startswith("cp1252") and any(ord(c) > 127 for c in unit):
                hint = f" (the file was read as Windows-1252 because {self.encoding[8:-1]})"
            raise self.fail(
                ln_u, f"unknown unit {unit!r} for {quantity}; accepted: {', '.join(units_of(quantity))}{hint}"
            )
        if info[0] != quantity:
            raise self.fail(
                ln_u,
                f"unit {unit!r} is a {info[0]} unit but Quantity is {fq[0]}; "
                f"accepted: {', '.join(units_of(quantity))}",
            )

        # Sample rate
        ln_r, fr = required("sample rate", "Sample rate")
        no_extra(ln_r, fr, 2, "Sample rate")
        rate = _HeaderNumber(fr[0], ln_r, "sample rate", self.source)
        if len(fr) > 1 and fr[1].lower() != "hz":
            raise self.fail(ln_r, f"sample rate unit {fr[1]!r} is not Hz")
        if not rate.value > 0:
            raise self.fail(ln_r, f"sample rate {fr[0]!r} Hz must be positive")
        numbers.append(rate)

        # Samples (optional)
        samples = None
        if "samples" in fields:
            ln_s, fs = fields["samples"]
            no_extra(ln_s, fs, 1, "Samples")
            if not fs or not re.fullmatch(r"\+?\d+", fs[0]):
                raise self.fail(ln_s, f"Samples {';'.join(fs)!r} is not a whole number of samples")
            samples = (int(fs[0]), ln_s)

        # Trigger (optional; missing means delay 0)
        delay = 0.0
        if "trigger" in fields:
            ln_t, ft = fields["trigger"]
            if not ft or ft[0].lower() != "external":
                raise self.fail(
                    ln_t,
                    f"trigger {';'.join(ft)!r} is not External: only the PLC's external trigger "
                    "ties the record to the command table",
                )
            if len(ft) < 2:
                raise self.fail(ln_t, "Trigger has no delay; expected Trigger;External;<delay>;ms")
            if len(ft) < 3:
                raise self.fail(ln_t, f"trigger delay {ft[1]!r} has no unit; expected ms")
            no_extra(ln_t, ft, 3, "Trigger")
            d = _HeaderNumber(ft[1], ln_t, "trigger delay", self.source)
            if ft[2] not in ("ms", "s"):
                raise self.fail(ln_t, f"trigger delay unit {ft[2]!r} is not ms (or s)")
            delay = d.value / 1e3 if ft[2] == "ms" else d.value
            numbers.append(d)

        return {
            "quantity": quantity,
            "unit": unit,
            "scale": info[1],
            "rate": rate.value,
            "delay": delay,
            "samples": samples,
            "numbers": numbers,
        }

    # ---- data block
    def _data(self, pos: int, data_line: int, header: dict) -> tuple[np.ndarray, int]:
        text = self.text
        if pos >= len(text):
            raise self.fail(data_line, "the file ends after [Data]: no column-title line and no data (truncated?)")
        title, pos, _ = _split_line(text, pos)
        title_line = data_line + 1
        self._check_cr(title, title_line)
        cols = [c.strip() for c in title.split(";")]
        if not title.strip():
            raise self.fail(title_line, "blank line where the column-title line (e.g. 't [s];a [m/s²]') belongs")
        if all(_looks_numeric(c) for c in cols):
            raise self.fail(
                title_line, f"expected the column-title line (e.g. 't [s];a [m/s²]'), found a data row {title!r}"
            )
        if len(cols) not in (1, 2):
            raise self.fail(title_line, f"{len(cols)} columns in {title!r}; expected 'time;value' or 'value'")
        self._check_titles(cols, title_line, header)
        ncols = len(cols)
        first = title_line + 1  # line number of the first data row

        body = text[pos:]
        if body and not body.endswith(("\n", "\r")):
            last = first + body.count("\n")
            raise self.fail(last, "the last line has no line ending: the file is truncated")
        block = body.rstrip()
        # An [End] line (the serial frame's end) may close the block.
        tail = block.rfind("\n")
        if block[tail + 1 :].strip().lower() == "[end]":
            block = block[: max(tail, 0)].rstrip() if tail >= 0 else ""
        if not block.strip():
            raise self.fail(title_line, "the data block is empty: no rows after the column-title line")
        n_rows = block.count("\n") + 1

        sep = self._decimal_separator(block, first, header["numbers"])
        values = self._fast(block, ncols, n_rows, sep)
        if values is None:
            self._slow_scan(block, ncols, first, sep)
            # Safety net: the scan names every fault the fast path can trip on.
            raise self.fail(first, "the numeric block cannot be read")
        bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
        if bad.size:
            row = int(bad[0])
            raise self.fail(first + row, f"value out of range (overflows to infinity) in {self._row_text(block, row)!r}")
        if ncols == 2:
            self._check_time(values[:, 0], block, first, header)
        return values[:, -1].copy(), n_rows

    def _check_titles(self, cols: list[str], line: int, header: dict) -> None:
        m = _BRACKET_UNIT.search(cols[-1])
        if m:
            u = m.group(1).strip()
            info = UNITS.get(u)
            if info is None or info[0] != header["quantity"] or info[1] != header["scale"]:
                raise self.fail(
                    line, f"the value column is titled in {u!r} but the header says Unit {header['unit']!r}"
                )
        if len(cols) == 2:
            m = _BRACKET_UNIT.search(cols[0])
            if m and m.group(1).strip() != "s":
                raise self.fail(line, f"the time column is in {m.group(1).strip()!r}; expected s")

    def _decimal_separator(self, block: str, first: int, numbers: list[_HeaderNumber]) -> str | None:
        comma, dot = block.find(","), block.find(".")
        if comma >= 0 and dot >= 0:
            later = max(comma, dot)
            c_line = first + block.count("\n", 0, comma)
            d_line = first + block.count("\n", 0, dot)
            raise self.fail(
                first + block.count("\n", 0, later),
                f"mixed decimal separators: ',' on line {c_line} and '.' on line {d_line}; "
                "one file uses one separator",
            )
        sep = "," if comma >= 0 else "." if dot >= 0 else None
        where = first + block.count("\n", 0, comma if comma >= 0 else dot) if sep else None
        for n in sorted(numbers, key=lambda n: n.line):
            if n.sep is None:
                continue
            if sep is None:
                sep, where = n.sep, n.line
            elif n.sep != sep:
                raise self.fail(
                    n.line,
                    f"mixed decimal separators: {n.text!r} uses {n.sep!r} but line {where} uses {sep!r}; "
                    "one file uses one separator",
                )
        return sep

    def _fast(self, block: str, ncols: int, n_rows: int, sep: str | None) -> np.ndarray | None:
        """The rows as an (n_rows, ncols) array, or None if anything is off (the slow scan then names it)."""
        try:
            b = block.encode("ascii")
        except UnicodeEncodeError:
            return None
        if b.translate(None, _DATA_BYTES):
            return None
        if b.count(b"\r") != b.count(b"\r\n"):
            return None
        a = np.frombuffer(b, dtype=np.uint8)
        marks = a[(a == _SEMICOLON) | (a == _NEWLINE)]
        if ncols == 2:
            if marks.size != 2 * n_rows - 1 or not (
                np.all(marks[0::2] == _SEMICOLON) and np.all(marks[1::2] == _NEWLINE)
            ):
                return None
        elif marks.size != n_rows - 1 or (marks.size and not np.all(marks == _NEWLINE)):
            return None
        if sep == ",":
            block = block.replace(",", ".")
        try:
            values = np.loadtxt(io.StringIO(block), delimiter=";", comments=None, ndmin=2, dtype=np.float64)
        except ValueError:
            return None
        if values.shape != (n_rows, ncols):
            return None  # e.g. a blank line, which loadtxt skips
        return values

    def _slow_scan(self, block: str, ncols: int, first: int, sep: str | None) -> None:
        """Find and raise the first bad row (runs only when the fast path failed)."""
        for i, line in enumerate(block.split("\n")):
            lineno = first + i
            if line.endswith("\r"):
                line = line[:-1]
            self._check_cr(line, lineno)
            if not line.strip():
                raise self.fail(lineno, "blank line inside the data block")
            if line.strip().lower() == "[end]":
                raise self.fail(lineno, "[End] before the last line: nothing may follow it")
            parts = line.split(";")
            if len(parts) != ncols:
                raise self.fail(
                    lineno,
                    f"{len(parts)} field(s) in {line.strip()!r}; the column-title line has {ncols}",
                )
            for j, p in enumerate(parts):
                tok = p.strip()
                col = "time" if (ncols == 2 and j == 0) else "value"
                if not tok:
                    raise self.fail(lineno, f"empty {col} field in {line.strip()!r}")
                if _NOT_FINITE.fullmatch(tok):
                    raise self.fail(lineno, f"{col} {tok!r} is not a finite number (NaN and infinity are not allowed)")
                norm = tok.replace(",", ".") if sep == "," else tok
                if (sep == "," and "." in tok) or (sep == "." and "," in tok):
                    raise self.fail(lineno, f"{col} {tok!r} uses a different decimal separator than the file ({sep!r})")
                if not _NUMBER.fullmatch(norm):
                    raise self.fail(lineno, f"{col} {tok!r} is not a number")

    @staticmethod
    def _row_text(block: str, row: int) -> str:
        start = 0
        for _ in range(row):
            start = block.index("\n", start) + 1
        end = block.find("\n", start)
        return block[start : end if end >= 0 else len(block)].strip()

    def _check_time(self, t: np.ndarray, block: str, first: int, header: dict) -> None:
        rate, delay = header["rate"], header["delay"]
        dt = 1.0 / rate
        n = t.size
        lines = block.split("\n", 2)
        q0 = _resolution(lines[0].split(";")[0])
        tol0 = 0.5 * q0 + TIME_TOLERANCE * dt + 1e-12 * abs(t[0])
        if not (abs(t[0] - delay) <= tol0 or abs(t[0]) <= tol0):
            raise self.fail(
                first,
                f"the time column starts at {t[0]:.9g} s; expected 0 or the trigger delay {delay:.9g} s",
            )
        if n < 2:
            return
        last = block[block.rfind("\n") + 1 :]
        q = max(_resolution(lines[1].split(";")[0]), _resolution(last.split(";")[0]))
        i = np.arange(n, dtype=np.float64)
        # Consecutive steps: catches a dropped, repeated or swapped row anywhere.
        step = np.diff(t)
        bad = np.flatnonzero(np.abs(step - dt) > TIME_TOLERANCE * dt + 2 * q + 1e-12 * np.abs(t[1:]))
        if bad.size:
            r = int(bad[0]) + 1
            raise self.fail(
                first + r,
                f"time {t[r]:.9g} s follows {t[r - 1]:.9g} s: a step of {step[r - 1]:.6g} s, but the sample "
                f"rate {rate:g} Hz means {dt:.6g} s (more than {TIME_TOLERANCE * 100:g} % off; a row missing or repeated?)",
            )
        # Accumulated drift: the time column's sample rate against the header's.
        dev = np.abs(t - t[0] - i * dt)
        bad = np.flatnonzero(dev > TIME_TOLERANCE * i * dt + q + 1e-12 * np.abs(t))
        if bad.size:
            r = int(bad[0])
            implied = r / (t[r] - t[0]) if t[r] != t[0] else float("inf")
            raise self.fail(
                first + r,
                f"the time column implies a sample rate of {implied:.6g} Hz up to this row, but the header "
                f"says {rate:g} Hz (they must agree within {TIME_TOLERANCE * 100:g} %)",
            )


def _resolution(token: str) -> float:
    """The last printed digit's place value of a number as written (0.000039 -> 1e-6)."""
    m = re.fullmatch(r"\s*[+-]?\d*(?:[.,](\d*))?(?:[eE]([+-]?\d+))?\s*", token)
    if not m:
        return 0.0
    frac = len(m.group(1) or "")
    exp = max(-300, min(300, int(m.group(2) or 0)))
    return 10.0 ** (exp - frac)
