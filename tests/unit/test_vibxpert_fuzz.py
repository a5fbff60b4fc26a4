"""Property-based fuzzing of the export parser: it raises only ExportFormatError, and never hangs."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.vibxpert.errors import ExportFormatError
from rig.vibxpert.parser import parse_export
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.writer import format_export

# Generous per-example deadline: a parse takes milliseconds, so only a real
# hang (or quadratic blow-up) trips it, not a loaded two-core machine.
FUZZ = settings(
    deadline=timedelta(seconds=3),
    suppress_health_check=[HealthCheck.too_slow],
)


def _valid_files() -> list[bytes]:
    rng = np.random.default_rng(7)
    out = []
    for unit, q, dec, eol, enc, with_time, delay in [
        ("m/s²", "acceleration", ".", "\n", "utf-8", True, 0.0),
        ("g", "acceleration", ",", "\r\n", "utf-8-sig", True, 1.5e-3),
        ("µm", "displacement", ",", "\r\n", "cp1252", False, 0.0),
        ("mm/s", "velocity", ".", "\n", "cp1252", True, 0.25e-3),
    ]:
        rec = ExportRecord(q, unit, 2560.0, rng.normal(size=40), trigger_delay_s=delay,
                           metadata={"Device": "VIB 5.325;SN 54-0417", "Comment": "f=20 Hz c=100 % valves=dual"})
        text = format_export(rec, decimal=dec, with_time=with_time, digits=6)
        out.append(text.replace("\n", eol).encode(enc))
    return out


VALID = _valid_files()


def _check(data: bytes) -> None:
    try:
        rec = parse_export(data, source="fuzz.txt")
    except ExportFormatError as err:
        assert err.file == "fuzz.txt"
        assert err.message
        n_lines = data.count(b"\n") + 1
        assert err.line is None or 1 <= err.line <= n_lines, (err.line, n_lines)
        assert str(err).startswith("fuzz.txt")
        return
    # Whatever is accepted is a sound record.
    assert isinstance(rec, ExportRecord)
    assert rec.values.ndim == 1 and rec.values.size >= 1
    assert np.all(np.isfinite(rec.values))
    assert rec.sample_rate_hz > 0 and np.isfinite(rec.trigger_delay_s)
    assert rec.quantity in ("acceleration", "velocity", "displacement")


def test_valid_seeds_parse():
    for data in VALID:
        assert parse_export(data).values.size == 40


@settings(FUZZ, max_examples=300)
@given(st.binary(max_size=3000))
def test_arbitrary_bytes(data):
    _check(data)


@settings(FUZZ, max_examples=150)
@given(st.sampled_from(VALID), st.binary(max_size=400))
def test_valid_header_then_garbage(seed, tail):
    head = seed[: seed.index(b"[Data]") + 8]
    _check(head + tail)


_mutation = st.one_of(
    st.tuples(st.just("set"), st.floats(0, 1), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.binary(min_size=1, max_size=12)),
    st.tuples(st.just("delete"), st.floats(0, 1), st.integers(1, 40)),
    st.tuples(st.just("truncate"), st.floats(0, 1), st.just(0)),
    st.tuples(st.just("dupline"), st.floats(0, 1), st.just(0)),
    st.tuples(
        st.just("token"),
        st.floats(0, 1),
        st.sampled_from([b"nan", b"inf", b",", b".", b";", b"\r", b"\n", b"e", b"-", b"[End]\n", b"[Data]\n",
                         b"\xb2", b"\xc2", b"\xef\xbb\xbf", b"\x00", b" ", b"1e999", b"Samples;3\n"]),
    ),
)


@settings(FUZZ, max_examples=400)
@given(st.sampled_from(VALID), st.lists(_mutation, min_size=1, max_size=4))
def test_mutated_valid_files(seed, mutations):
    data = bytearray(seed)
    for kind, where, arg in mutations:
        if not data:
            break
        i = min(int(where * len(data)), len(data) - 1)
        if kind == "set":
            data[i] = arg
        elif kind in ("insert", "token"):
            data[i:i] = arg
        elif kind == "delete":
            del data[i : i + arg]
        elif kind == "truncate":
            del data[i:]
        elif kind == "dupline":
            start = data.rfind(b"\n", 0, i) + 1
            end = data.find(b"\n", i)
            end = len(data) if end < 0 else end + 1
            data[start:start] = data[start:end]
    _check(bytes(data))
