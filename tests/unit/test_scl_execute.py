"""The SCL interpreter's CPU semantics on small sources: wrap-around, DIV/MOD, REAL, rounding,
shifts and conversions, the S7 layout of a DB, the OBs' schedule, and STOP with file:line on a
runtime error."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import pytest

from rig.plc.scl.compile import CompileError
from rig.plc.scl.execute import Cpu, SclLoadError

OB_TEMP = "VAR_TEMP\n  info : ARRAY[0..19] OF BYTE;\n"


def program(body: str, fields: str, temps: str = "", extra: str = "") -> Cpu:
    src = f"""DATA_BLOCK DB1
  STRUCT
{fields}
  END_STRUCT
BEGIN
END_DATA_BLOCK
{extra}
ORGANIZATION_BLOCK OB35
{OB_TEMP}{temps}END_VAR
BEGIN
{body}
END_ORGANIZATION_BLOCK
"""
    return Cpu(src, "t.scl")


def test_int_and_dint_wrap_as_the_cpu_does():
    cpu = program("DB1.a := 32767 + DB1.one; DB1.b := -DB1.min; DB1.c := DB1.big * 2; DB1.d := ABS(DB1.min);",
                  "one : INT := 1; min : INT := -32768; big : DINT := 2147483647; a, b, d : INT; c : DINT;")
    cpu.cycle(0)
    f = cpu.fields(1)
    assert (f["a"], f["b"], f["c"], f["d"]) == (-32768, -32768, -2, -32768)


def test_div_and_mod_truncate_toward_zero():
    cpu = program("DB1.q := DB1.x DIV DB1.y; DB1.r := DB1.x MOD DB1.y; DB1.s := DB1.x / DB1.y;",
                  "x : INT := -7; y : INT := 2; q, r, s : INT;")
    cpu.cycle(0)
    assert (cpu.fields(1)["q"], cpu.fields(1)["r"], cpu.fields(1)["s"]) == (-3, -1, -3)


def test_real_is_single_precision_and_round_goes_half_to_even():
    cpu = program("DB1.r := DB1.x + 0.1; DB1.a := ROUND(DB1.h); DB1.b := ROUND(DB1.h + 1.0); "
                  "DB1.c := TRUNC(-DB1.h - 2.0); DB1.i := REAL_TO_INT(DB1.h * 5.0);",
                  "x : REAL := 1.0; h : REAL := 0.5; r : REAL; a, b, c : DINT; i : INT;")
    cpu.cycle(0)
    f = cpu.fields(1)
    assert f["r"] == struct.unpack(">f", struct.pack(">f", 1.1))[0]
    assert (f["a"], f["b"], f["c"], f["i"]) == (0, 2, -2, 2)


def test_shifts_conversions_and_bit_strings():
    cpu = program("DB1.w := SHL(IN := DB1.w0, N := 12); DB1.v := SHR(IN := DB1.w0, N := 4); "
                  "DB1.i := WORD_TO_INT(DB1.w0 OR W#16#8000); DB1.d := DINT_TO_DWORD(DB1.neg); "
                  "DB1.k := DINT_TO_INT(DB1.far); DB1.nb := NOT DB1.w0; DB1.z := SHL(IN := DB1.w0, N := 16);",
                  "w0 : WORD := W#16#0ABC; w, v, nb, z : WORD; i : INT; d : DWORD; neg : DINT := -1; "
                  "far : DINT := 70000; k : INT;")
    cpu.cycle(0)
    f = cpu.fields(1)
    assert (f["w"], f["v"], f["i"], f["d"]) == (0xC000, 0x00AB, -0x8000 + 0x0ABC, 0xFFFFFFFF)
    assert (f["k"], f["nb"], f["z"]) == (70000 - 65536, 0xF543, 0)


def test_a_db_is_laid_out_as_step7_does():
    cpu = program("DB1.b2 := TRUE; DB1.n := 258; DB1.arr[2] := TRUE; DB1.t[1] := -2;",
                  "b1, b2 : BOOL; n : INT; c : BYTE; arr : ARRAY[0..9] OF BOOL; t : ARRAY[0..1] OF INT; "
                  "d : DINT;")
    cpu.cycle(0)
    raw = bytes(cpu.db[1])
    # b1 0.0, b2 0.1, n 2, c 4, arr 6.0.. (word-aligned, 2 bytes), t 8, d 12: 16 bytes
    assert len(raw) == 16
    assert raw[0] == 0b10 and raw[2:4] == b"\x01\x02" and raw[6] == 0b100 and raw[10:12] == b"\xff\xfe"


def test_loops_case_and_temps():
    cpu = program("""s := 0;
FOR k := 1 TO 10 BY 3 DO s := s + k; END_FOR;
WHILE s < 100 DO s := s * 2; IF s > 60 THEN EXIT; END_IF; END_WHILE;
REPEAT s := s - 1; UNTIL s <= 60 END_REPEAT;
CASE s OF 1..59: DB1.x := 1; 60: DB1.x := 2; ELSE DB1.x := 3; END_CASE;
DB1.y := s;""", "x, y : INT;", temps="  s, k : INT;\n")
    cpu.cycle(0)
    # 1+4+7+10 = 22 -> 44 -> 88 (EXIT) -> 60
    assert (cpu.fields(1)["x"], cpu.fields(1)["y"]) == (2, 60)


def test_an_index_out_of_range_stops_the_cpu_naming_the_line():
    cpu = program("DB1.t[0] := 5;\nPQW256 := W#16#1234;\nDB1.t[DB1.i] := 1;", "i : INT := 2; t : ARRAY[0..1] OF INT;")
    cpu.cycle(0)
    assert cpu.mode == "STOP"
    assert cpu.stop_reason is not None and cpu.stop_reason.startswith("t.scl:15: OB35: array index 2 outside 0..1")
    assert cpu.output_word(256) == 0 and not cpu.cycle(1)
    cpu.db[1][0:2] = b"\x00\x01"
    cpu.restart()
    assert cpu.cycle(2) and cpu.output_word(256) == 0x1234


def test_division_by_zero_stops_the_cpu():
    cpu = program("DB1.q := 10 / DB1.z;", "z, q : INT;")
    cpu.cycle(0)
    assert cpu.mode == "STOP" and cpu.stop_reason == "t.scl:13: OB35: integer division by zero"


def test_ob100_first_then_ob35_then_ob1_and_missing_ob80_stops():
    extra = f"""ORGANIZATION_BLOCK OB100
{OB_TEMP}END_VAR
BEGIN
DB1.log := DB1.log * 10 + 1;
END_ORGANIZATION_BLOCK
ORGANIZATION_BLOCK OB1
{OB_TEMP}END_VAR
BEGIN
DB1.log := DB1.log * 10 + 3;
END_ORGANIZATION_BLOCK
"""
    cpu = program("DB1.log := DB1.log * 10 + 2; DB1.tck := TIME_TO_DINT(TIME_TCK());", "log, x : DINT; tck : DINT;",
                  extra=extra)
    cpu.cycle(40)
    cpu.cycle(50)
    assert cpu.fields(1)["log"] == 12323 and cpu.fields(1)["tck"] == 50
    cpu.interrupt(80)
    assert cpu.mode == "STOP" and "OB80 is not loaded" in (cpu.stop_reason or "")


def test_fb_instance_and_its_db():
    extra = """FUNCTION_BLOCK FB5
VAR_INPUT inc : INT; END_VAR
VAR_OUTPUT total : INT; END_VAR
VAR n : INT := 100; END_VAR
BEGIN
n := n + inc; total := n;
END_FUNCTION_BLOCK
DATA_BLOCK DB5 FB5
BEGIN
END_DATA_BLOCK
"""
    cpu = program("FB5.DB5(inc := 7); DB1.x := DB5.total;", "x : INT;", extra=extra)
    cpu.cycle(0)
    cpu.cycle(1)
    assert cpu.fields(1)["x"] == 114 and cpu.fields(5) == {"inc": 7, "total": 114, "n": 114}


def test_a_source_the_checker_refuses_is_not_loaded_and_fcs_are_not_compiled():
    with pytest.raises(SclLoadError, match="t.scl:13"):
        program("DB1.x := DB1.y;", "x : INT; y : DINT;")
    fc = "FUNCTION FC1 : INT\nVAR_INPUT a : INT; END_VAR\nBEGIN\nFC1 := a;\nEND_FUNCTION\n"
    with pytest.raises(CompileError, match="FC1"):
        program("DB1.x := FC1(a := 1);", "x : INT;", extra=fc)


def test_the_rig_program_runs_faster_than_real_time():
    """1 ms cycles: at least 5 times real time while idle on a loaded 2-core machine (measured
    ~60,000 cycles/s on a quiet one)."""
    cpu = Cpu.from_file(Path(__file__).resolve().parents[2] / "rig" / "plc" / "s7" / "ehes_rig.scl")
    cpu.set_input_byte(0, 7)
    cpu.set_input_word(260, 13824)
    t0 = time.process_time()
    for k in range(2000):
        cpu.cycle(k)
    assert cpu.mode == "RUN" and 2000 / (time.process_time() - t0) > 5000


def test_a_loop_that_never_ends_and_an_address_outside_the_io_stop_the_cpu():
    cpu = program("WHILE DB1.x = 0 DO DB1.y := DB1.y + 1; END_WHILE;", "x, y : INT;")
    cpu.cycle(0)
    assert cpu.mode == "STOP" and "t.scl:13: OB35: a loop ran 100000 times" in (cpu.stop_reason or "")
    cpu = program("DB1.w := PIW2000;", "w : WORD;")
    cpu.cycle(0)
    assert cpu.mode == "STOP" and (cpu.stop_reason or "").startswith("t.scl:13: OB35: an address outside its DB")
