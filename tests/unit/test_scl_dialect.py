"""The SCL dialect scan (tests/scl_dialect.py): the real source passes, every known V5 mistake fails.

This is no compiler (see tests/scl_dialect.py and docs/plc-interface.md, "Compiling").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.scl_dialect import problems

SCL = Path(__file__).resolve().parents[2] / "rig" / "plc" / "s7" / "ehes_rig.scl"

DECLS = """
VAR
  flagsW : WORD;
  Cs1, Cs2 : DWORD;
  di : BYTE;
  Mask, Out1 : INT;
END_VAR
"""


def test_the_program_source_passes_the_scan():
    assert problems(SCL.read_text()) == []


@pytest.mark.parametrize("line", [
    # the lines the review found (issue 18), as they were
    "FB100.DB110(Startup := FALSE, Position := PIW260, EndStopOk := I0.0 AND I0.1);",
    "PQW256 := DB110.Out1;",
    "PQW258 := 0;",
    "estopReq := (DB100.Estop <> 0) OR ((INT_TO_WORD(DB100.Command) AND INT_TO_WORD(C_ESTOP)) <> 0);",
    "IF (INT_TO_WORD(Mask) AND W#16#0001) <> 0 THEN Out1 := DB101.Table1[i]; END_IF;",
    # and their relatives
    "flagsW := 0;",
    "IF flagsW <> 0 THEN Out1 := 1; END_IF;",
    "IF 0 = Cs1 THEN Out1 := 1; END_IF;",
    "Cs1 := 5;",
    "IF INT_TO_WORD(Mask) = 3 THEN Out1 := 1; END_IF;",
    "PQB4 := 1;",
    "Out1 := PIW262 + 1;",
])
def test_each_known_v5_type_mismatch_is_found(line):
    found = problems(DECLS + line + "\n")
    assert found and all(p.startswith("line 8:") for p in found), found


@pytest.mark.parametrize("line", [
    "FB100.DB110(Startup := FALSE, Position := WORD_TO_INT(PIW260), EndStopOk := (di AND B#16#03) = B#16#03);",
    "PQW256 := INT_TO_WORD(DB110.Out1);",
    "PQW258 := W#16#0;",
    "PQB4 := B#16#01;",
    "IF (INT_TO_WORD(Mask) AND W#16#0001) <> W#16#0 THEN Out1 := 1; END_IF;",
    "IF Mask <> 0 THEN Out1 := 0; END_IF;  // INT against an INT literal is fine",
    "IF ABS(INT_TO_DINT(Out1)) <= 277 THEN Out1 := 0; END_IF;",
    "Out1 := WORD_TO_INT(flagsW); // flagsW := 0; in a comment is ignored",
])
def test_correct_v5_lines_pass(line):
    assert problems(DECLS + line + "\n") == []
