"""VIBXPERT export parser: the spec's rules, every encoding/separator/line ending/unit, every error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.errors import RigError
from rig.vibxpert.errors import ExportFormatError
from rig.vibxpert.parser import parse_export
from rig.vibxpert.record import STANDARD_GRAVITY, ExportRecord
from rig.vibxpert.writer import format_export

RATE = 2560.0
N = 64


def lines_for(
    *,
    n: int = N,
    rate: float = RATE,
    quantity: str = "Acceleration",
    unit: str = "m/s²",
    title: str | None = None,
    decimal: str = ".",
    with_time: bool = True,
    trigger: str | None = "External;0.0;ms",
    samples: int | None = None,
    values=None,
    t0: float = 0.0,
) -> list[str]:
    """An export as a list of lines (no terminators). Header lines 1–14, [Data] 15, title 16, rows from 17."""
    head = [
        "PRUFTECHNIK VIBXPERT II;Time waveform",
        "Device;VIB 5.325;SN 54-0417",
        "Measurement point;EHES/Rod/Axial",
        "Measurement ID;000123",
        "Date;10.01.2016",
        "Time;14:32:05",
        "Sensor;VIB 6.142R",
        "Sensitivity;1.02;mV/(m/s²)",
        f"Quantity;{quantity}",
        f"Unit;{unit}",
        f"Trigger;{trigger}" if trigger is not None else "Comment2;no trigger line",
        f"Sample rate;{rate:g};Hz",
        f"Samples;{n if samples is None else samples}",
        "Comment;f=20 Hz c=100 % valves=dual",
        "[Data]",
    ]
    if title is None:
        title = f"t [s];a [{unit}]" if with_time else f"a [{unit}]"
    v = np.arange(1, n + 1) * 0.125 if values is None else values
    rows = []
    for i, x in enumerate(v):
        val = f"{x:.6g}"
        rows.append(f"{t0 + i / rate:.6f};{val}" if with_time else val)
    if decimal == ",":
        rows = [r.replace(".", ",") for r in rows]
    return head + [title] + rows


FIRST_ROW = 17  # line number of the first data row in lines_for()
R = FIRST_ROW - 1  # its index in the list


def to_bytes(lines: list[str], eol: str = "\n", encoding: str = "utf-8", final: bool = True) -> bytes:
    return (eol.join(lines) + (eol if final else "")).encode(encoding)


def parse_lines(lines, **kw) -> ExportRecord:
    return parse_export(to_bytes(lines, **kw), source="test.txt")


def expect_error(data: bytes | list[str], line: int | None, *words: str) -> ExportFormatError:
    if isinstance(data, list):
        data = to_bytes(data)
    with pytest.raises(ExportFormatError) as ei:
        parse_export(data, source="bad.txt")
    err = ei.value
    assert err.file == "bad.txt"
    assert err.line == line, f"line {err.line} != {line}: {err}"
    msg = str(err)
    assert msg.startswith("bad.txt" + (f", line {line}: " if line is not None else ": "))
    for w in words:
        assert w.lower() in msg.lower(), f"{w!r} not in {msg!r}"
    assert isinstance(err, RigError)
    return err


# --------------------------------------------------------------------------- valid input


def test_spec_example_parses_to_si_with_metadata():
    rec = parse_lines(lines_for())
    assert rec.quantity == "acceleration"
    assert rec.unit == "m/s²"
    assert rec.sample_rate_hz == RATE
    assert rec.source == "test.txt"
    np.testing.assert_array_equal(rec.values, np.arange(1, N + 1) * 0.125)
    assert rec.values.dtype == np.float64
    np.testing.assert_allclose(rec.t, np.arange(N) / RATE)
    # every header line is kept, key as written
    assert rec.metadata["Device"] == "VIB 5.325;SN 54-0417"
    assert rec.metadata["Sensitivity"] == "1.02;mV/(m/s²)"
    assert rec.metadata["PRUFTECHNIK VIBXPERT II"] == "Time waveform"
    assert rec.metadata["Comment"] == "f=20 Hz c=100 % valves=dual"
    assert not rec.values.flags.writeable


@pytest.mark.parametrize(
    "quantity,unit,scale",
    [
        ("Acceleration", "m/s²", 1.0),
        ("Acceleration", "m/s^2", 1.0),
        ("Acceleration", "m/s2", 1.0),
        ("Acceleration", "g", STANDARD_GRAVITY),
        ("Velocity", "mm/s", 1e-3),
        ("Velocity", "m/s", 1.0),
        ("Displacement", "µm", 1e-6),  # U+00B5 micro sign
        ("Displacement", "μm", 1e-6),  # U+03BC Greek mu
        ("Displacement", "um", 1e-6),
        ("Displacement", "mm", 1e-3),
        ("Displacement", "m", 1.0),
    ],
)
def test_every_unit_converts_to_si(quantity, unit, scale):
    rec = parse_lines(lines_for(quantity=quantity, unit=unit))
    assert rec.quantity == quantity.lower()
    assert rec.unit == unit
    np.testing.assert_allclose(rec.values, np.arange(1, N + 1) * 0.125 * scale, rtol=1e-15)


@pytest.mark.parametrize("unit", ["m/s²", "µm"])
@pytest.mark.parametrize("encoding", ["utf-8", "utf-8-sig", "cp1252"])
def test_encodings(encoding, unit):
    quantity = "Acceleration" if unit == "m/s²" else "Displacement"
    data = to_bytes(lines_for(quantity=quantity, unit=unit), encoding=encoding)
    if encoding == "cp1252":  # the ² and µ signs are single bytes here, two in UTF-8
        assert ("\u00b2".encode("cp1252") in data) or ("\u00b5".encode("cp1252") in data)
        with pytest.raises(UnicodeDecodeError):
            data.decode("utf-8")
    if encoding == "utf-8-sig":
        assert data.startswith(b"\xef\xbb\xbf")
    rec = parse_export(data)
    assert rec.unit == unit
    assert rec.source == "<memory>"
    assert rec.metadata["Sensitivity"] == "1.02;mV/(m/s²)"
    assert list(rec.metadata)[0] == "PRUFTECHNIK VIBXPERT II"  # BOM not glued to the first key


@pytest.mark.parametrize("eol", ["\n", "\r\n"])
@pytest.mark.parametrize("decimal", [".", ","])
def test_line_endings_and_decimal_separators(eol, decimal):
    lines = lines_for(decimal=decimal, t0=1.5e-3)
    lines[10] = "Trigger;External;1" + decimal + "5;ms"
    rec = parse_lines(lines, eol=eol)
    np.testing.assert_allclose(rec.values, np.arange(1, N + 1) * 0.125)
    assert rec.trigger_delay_s == pytest.approx(1.5e-3, rel=1e-15)


def test_lone_cr_at_file_end_ends_the_last_line():
    data = to_bytes(lines_for(), eol="\r\n", final=False) + b"\r"
    assert parse_export(data).values.size == N


def test_value_only_column():
    rec = parse_lines(lines_for(with_time=False))
    np.testing.assert_allclose(rec.values, np.arange(1, N + 1) * 0.125)


def test_keys_case_insensitive_blanks_ignored_unknown_kept():
    lines = lines_for()
    lines[8] = "  QUANTITY ;  acceleration "
    lines[11] = " sample   RATE ; 2560 ; hz"
    lines.insert(1, "Operator;J. Doe")
    rec = parse_lines(lines)
    assert rec.quantity == "acceleration" and rec.sample_rate_hz == RATE
    assert rec.metadata["Operator"] == "J. Doe"
    assert rec.metadata["QUANTITY"] == "acceleration"


def test_trigger_delay_applied_to_time_axis():
    lines = lines_for(t0=2.5e-3)
    lines[10] = "Trigger;External;2.5;ms"
    rec = parse_lines(lines)
    assert rec.trigger_delay_s == pytest.approx(2.5e-3)
    np.testing.assert_allclose(rec.t, 2.5e-3 + np.arange(N) / RATE)
    # a time column counting from the first sample (0) is accepted too; the delay still applies
    lines = lines_for(t0=0.0)
    lines[10] = "Trigger;External;2.5;ms"
    assert parse_lines(lines).t[0] == pytest.approx(2.5e-3)


def test_missing_trigger_line_means_zero_delay():
    rec = parse_lines(lines_for(trigger=None))
    assert rec.trigger_delay_s == 0.0
    assert "Trigger" not in rec.metadata


def test_end_line_and_trailing_blank_lines_are_accepted():
    rec = parse_lines(lines_for() + ["[End]", "", ""])
    assert rec.values.size == N


def test_samples_line_optional():
    lines = lines_for()
    del lines[12]
    assert parse_lines(lines).values.size == N


def test_time_within_tolerance_is_accepted():
    # the time column's rate is 0.05 % off the header's: inside the 0.1 % rule
    lines = lines_for(n=2000, rate=RATE * (1 + 5e-4))
    lines[11] = f"Sample rate;{RATE:g};Hz"
    assert parse_lines(lines).values.size == 2000


@pytest.mark.parametrize("delay_ms", [0.0, 1.5])
@pytest.mark.parametrize("quantity,unit", [("acceleration", "g"), ("velocity", "mm/s"), ("displacement", "µm")])
def test_record_converts_to_periodic_displacement(quantity, unit, delay_ms):
    """A known displacement X sin(ωt) (t from the PLC trigger) comes back as harmonic 1 = -jX."""
    f, rate, periods = 20.0, 2560.0, 8
    duration = periods / f
    d = delay_ms / 1e3
    t = d + np.arange(int(round((duration - d) * rate)) + 1) / rate
    w = 2 * np.pi * f
    x_amp = 1.2e-3
    si = {
        "acceleration": -(w**2) * x_amp * np.sin(w * t),
        "velocity": w * x_amp * np.cos(w * t),
        "displacement": x_amp * np.sin(w * t),
    }[quantity]
    rec = ExportRecord(quantity, unit, rate, si, trigger_delay_s=d)
    parsed = parse_export(format_export(rec, decimal=",").encode("cp1252"))
    assert parsed.trigger_delay_s == pytest.approx(d, abs=1e-15)
    h = parsed.harmonics(f, duration, periods)
    assert h.amplitude(1) == pytest.approx(x_amp, rel=1e-6)
    assert h.phase_deg(1) == pytest.approx(-90.0, abs=1e-4)
    assert h.amplitude(2) < 1e-6 * x_amp


def test_path_and_source_naming(tmp_path):
    p = tmp_path / "run.txt"
    p.write_bytes(to_bytes(lines_for()))
    assert parse_export(p).source == str(p)
    assert parse_export(str(p)).source == str(p)
    assert parse_export(p, source="<serial COM3>").source == "<serial COM3>"


# --------------------------------------------------------------------------- bad input: one error each


def test_truncated_file_without_final_line_ending():
    lines = lines_for()
    lines[-1] = lines[-1][:-2]  # cut mid-number, as a copy interrupted mid-write leaves it
    expect_error(to_bytes(lines, final=False), FIRST_ROW + N - 1, "no line ending", "truncated")


def test_truncated_file_fewer_rows_than_samples():
    lines = lines_for()[:-5]
    expect_error(lines, 13, f"Samples says {N}", f"{N - 5} rows", "truncated")


def test_samples_count_mismatch_more_rows():
    expect_error(lines_for(samples=N - 1), 13, f"Samples says {N - 1}", f"{N} rows")


def test_samples_not_a_whole_number():
    lines = lines_for()
    lines[12] = "Samples;64.0"
    expect_error(lines, 13, "not a whole number")


def test_mixed_decimal_separators_in_data():
    lines = lines_for()
    lines[R + 9] = lines[R + 9].replace(".", ",")
    expect_error(lines, FIRST_ROW + 9, "mixed decimal separators", f"',' on line {FIRST_ROW + 9}", f"'.' on line {FIRST_ROW}")


def test_mixed_decimal_separators_header_and_data():
    lines = lines_for(decimal=",")
    lines[10] = "Trigger;External;0.0;ms"
    expect_error(lines, 11, "mixed decimal separators", "'0.0'")


def test_unknown_unit():
    expect_error(lines_for(unit="furlong/s²", title="t [s];a"), 10, "unknown unit", "'furlong/s²'", "m/s²")


def test_unknown_unit_names_the_encoding_fallback():
    # UTF-8 "m/s²" with a stray cp1252 byte elsewhere: decoded as cp1252, the unit reads "m/sÂ²"
    data = to_bytes(lines_for(title="t [s];a")).replace(b"Date;10.01.2016", b"Date;10.01.2016 \xe9")
    expect_error(data, 10, "unknown unit 'm/sÂ²'", "read as Windows-1252 because line 5 is not valid UTF-8")


def test_unit_of_the_wrong_quantity():
    expect_error(lines_for(quantity="Acceleration", unit="mm", title="t [s];a"), 10, "displacement unit", "Acceleration")


def test_column_title_unit_disagrees_with_header():
    expect_error(lines_for(unit="g", title="t [s];a [m/s²]"), 16, "'m/s²'", "'g'")


def test_time_column_not_in_seconds():
    expect_error(lines_for(title="t [ms];a [m/s²]"), 16, "time column", "'ms'")


def test_non_numeric_value():
    lines = lines_for()
    lines[R + 3] = "0.001172;abc"
    expect_error(lines, FIRST_ROW + 3, "'abc' is not a number")


def test_malformed_number():
    lines = lines_for()
    lines[R + 4] = "0.001563;1.2.3"
    expect_error(lines, FIRST_ROW + 4, "'1.2.3' is not a number")


@pytest.mark.parametrize("bad", ["NaN", "nan", "inf", "-Infinity"])
def test_nan_and_infinity_are_errors(bad):
    lines = lines_for()
    lines[R + 5] = f"0.001953;{bad}"
    expect_error(lines, FIRST_ROW + 5, "not a finite number", repr(bad))


def test_overflowing_value():
    lines = lines_for()
    lines[R + 6] = "0.002344;1e999"
    expect_error(lines, FIRST_ROW + 6, "out of range")


def test_empty_data_block():
    expect_error(lines_for()[:16], 16, "data block is empty")


def test_empty_data_block_before_end_line():
    expect_error(lines_for()[:16] + ["[End]"], 16, "data block is empty")


def test_file_ends_right_after_data_line():
    expect_error(lines_for()[:15], 15, "no column-title line")


def test_no_data_line():
    expect_error(lines_for()[:14], 14, "no [Data] line")


def test_empty_file():
    expect_error(b"", 1, "empty")
    expect_error(b"\r\n  \n", 1, "empty")


@pytest.mark.parametrize("index,label", [(8, "Quantity"), (9, "Unit"), (11, "Sample rate")])
def test_missing_required_header_line(index, label):
    lines = lines_for()
    del lines[index]
    expect_error(lines, 14, f"no {label!r} line", "required")


def test_unknown_quantity():
    lines = lines_for()
    lines[8] = "Quantity;Jerk"
    expect_error(lines, 9, "'Jerk'", "Acceleration, Velocity, Displacement")


@pytest.mark.parametrize(
    "value,words",
    [
        ("Sample rate;fast;Hz", ["'fast' is not a number"]),
        ("Sample rate;0;Hz", ["must be positive"]),
        ("Sample rate;2560;kHz", ["'kHz' is not Hz"]),
        ("Sample rate;;Hz", ["no value"]),
        ("Sample rate;nan;Hz", ["not a finite number"]),
    ],
)
def test_bad_sample_rate(value, words):
    lines = lines_for()
    lines[11] = value
    expect_error(lines, 12, *words)


@pytest.mark.parametrize(
    "value,words",
    [
        ("Trigger;Internal;0.0;ms", ["not External"]),
        ("Trigger;External", ["no delay"]),
        ("Trigger;External;0.0", ["no unit"]),
        ("Trigger;External;0.0;us", ["'us' is not ms"]),
        ("Trigger;External;soon;ms", ["'soon' is not a number"]),
    ],
)
def test_bad_trigger_line(value, words):
    lines = lines_for()
    lines[10] = value
    expect_error(lines, 11, *words)


def test_time_column_disagrees_with_sample_rate():
    lines = lines_for(n=2000, rate=RATE * 1.002)  # the time column runs 0.2 % fast
    lines[11] = f"Sample rate;{RATE:g};Hz"
    err = expect_error(lines, err_line_for_drift(), "implies a sample rate", "0.1 %")
    assert err.line > FIRST_ROW


def err_line_for_drift() -> int:
    # the first row where |t_i - i/fs| exceeds 0.1 % of i/fs plus the print resolution
    rate_file, dt = RATE * 1.002, 1 / RATE
    for i in range(1, 2000):
        t = round(i / rate_file, 6)
        if abs(t - i * dt) > 1e-3 * i * dt + 1e-6 + 1e-12:
            return FIRST_ROW + i
    raise AssertionError("no drift")


def test_dropped_row_in_time_column():
    lines = lines_for(n=3000)
    del lines[FIRST_ROW - 1 + 2500]  # row 2500 missing: its successor is 2 samples later
    lines[12] = "Samples;2999"
    expect_error(lines, FIRST_ROW + 2500, "a row missing or repeated")


def test_time_column_starting_elsewhere():
    expect_error(lines_for(t0=0.5), FIRST_ROW, "starts at 0.5 s", "trigger delay")


def test_wrong_number_of_fields():
    lines = lines_for()
    lines[R + 7] = "0.002734"
    expect_error(lines, FIRST_ROW + 7, "1 field(s)", "has 2")
    lines = lines_for(with_time=False)
    lines[R + 8] = "0.003125;1.0"
    expect_error(lines, FIRST_ROW + 8, "2 field(s)", "has 1")


def test_empty_field():
    lines = lines_for()
    lines[R + 2] = "0.000781;"
    expect_error(lines, FIRST_ROW + 2, "empty value field")


def test_blank_line_inside_data():
    lines = lines_for()
    lines.insert(R + 10, "")
    expect_error(lines, FIRST_ROW + 10, "blank line inside the data block")


def test_stray_carriage_return():
    lines = lines_for()
    lines[R + 1] = lines[R + 1] + "\r" + lines[R + 2]
    del lines[R + 2]
    expect_error(lines, FIRST_ROW + 1, "carriage return inside the line")
    lines = lines_for()
    lines[3] = "Measurement ID;1\r2"
    expect_error(lines, 4, "carriage return")


def test_old_mac_line_endings_rejected():
    expect_error(to_bytes(lines_for(), eol="\r"), 1, "carriage return")


def test_text_after_end_line():
    expect_error(lines_for() + ["[End]", "0.1;0.2"], FIRST_ROW + N, "[End] before the last line")


def test_neither_utf8_nor_cp1252():
    data = to_bytes(lines_for()).replace(b"Device;VIB", b"Device;\x81VIB")
    expect_error(data, 2, "0x81", "neither valid UTF-8 nor Windows-1252")


def test_bom_with_invalid_utf8():
    data = b"\xef\xbb\xbf" + to_bytes(lines_for(), encoding="cp1252")
    expect_error(data, 8, "byte-order mark", "0xB2")


def test_nul_byte():
    expect_error(to_bytes(lines_for(), encoding="utf-16-le"), 1, "NUL byte", "UTF-16")


def test_duplicate_header_key():
    lines = lines_for()
    lines.insert(12, "unit;g")
    expect_error(lines, 13, "'unit' appears twice", "lines 10 and 13")


def test_header_line_without_separator():
    lines = lines_for()
    lines[4] = "Date 10.01.2016"
    expect_error(lines, 5, "not key;value")


def test_unknown_section_in_header():
    lines = lines_for()
    lines.insert(1, "[Header]")
    expect_error(lines, 2, "section '[Header]'")


def test_data_row_before_data_line():
    lines = lines_for()
    del lines[14]  # the [Data] line; the title line then reads as a header line
    expect_error(lines, 16, "data row", "before the [Data] line")


def test_missing_column_title_line():
    lines = lines_for()
    del lines[15]
    expect_error(lines, 16, "column-title line", "found a data row")


def test_too_many_columns():
    expect_error(lines_for(title="t [s];a [m/s²];b"), 16, "3 columns")


def test_unreadable_path(tmp_path):
    with pytest.raises(ExportFormatError) as ei:
        parse_export(tmp_path / "nope.txt")
    assert ei.value.line is None and "cannot read" in str(ei.value) and "nope.txt" in str(ei.value)


def test_error_type_is_a_rig_error_with_fields():
    err = ExportFormatError("f.txt", 3, "what")
    assert isinstance(err, RigError) and isinstance(err, ValueError)
    assert (err.file, err.line, err.message) == ("f.txt", 3, "what")
    assert str(err) == "f.txt, line 3: what"
    import pickle

    assert str(pickle.loads(pickle.dumps(err))) == str(err)


def test_writer_reader_round_trip_exact():
    rng = np.random.default_rng(3)
    for unit in ("m/s²", "g"):
        rec = ExportRecord(
            "acceleration", unit, 25600.0, rng.normal(size=500), trigger_delay_s=0.123456789e-3,
            metadata={"Device": "VIB 5.325;SN 54-0417", "Operator": "x", "Comment": "c"},
        )
        back = parse_export(format_export(rec, digits=17, decimal=",").encode())
        np.testing.assert_allclose(back.values, rec.values, rtol=2 * np.finfo(float).eps, atol=0)
        assert back.trigger_delay_s == pytest.approx(rec.trigger_delay_s, rel=1e-15)
        assert back.sample_rate_hz == rec.sample_rate_hz
        for k, v in rec.metadata.items():
            assert back.metadata[k] == v
        assert math.isclose(back.t[-1], rec.t[-1], rel_tol=1e-15)


@pytest.mark.parametrize("decimal", [".", ","])
@pytest.mark.parametrize("with_time", [True, False])
def test_writer_rows_are_the_per_value_formats(decimal, with_time):
    """The writer formats all rows at once; each must still be f"{t:.9f};{v:.9g}" of its sample
    (with the decimal mark asked for), extremes included."""
    from rig.vibxpert.record import ExportRecord
    from rig.vibxpert.writer import format_export

    rng = np.random.default_rng(5)
    v = rng.normal(0, 3, 300) * 10.0 ** rng.integers(-15, 15, 300)
    v[:5] = [0.0, -0.0, 1e300, -5e-324, 123456789.0]
    rec = ExportRecord("acceleration", "m/s²", 25600.0, v, trigger_delay_s=-0.0125)
    text = format_export(rec, decimal=decimal, with_time=with_time)
    rows = text.split("[Data]\n", 1)[1].split("\n")[1:-1]
    t = np.arange(v.size) / 25600.0 - 0.0125
    want = [(f"{a:.9f};{b:.9g}" if with_time else f"{b:.9g}") for a, b in zip(t, v)]
    if decimal == ",":
        want = [w.replace(".", ",") for w in want]
    assert rows == want
    assert text.endswith("\n") and not text.endswith("\n\n")
