"""``rig plc check``: the shipped PLC program checks clean, and each of a corpus of wrong programs
(the shipped one with one mistake planted by a text substitution) exits 1 naming the planted line.
Exit codes: 0 clean, 1 problems, 2 a file that cannot be read."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

from rig.cli import main
from rig.plc.scl import check_text

SHIPPED = Path(__file__).resolve().parents[2] / "rig" / "plc" / "s7" / "ehes_rig.scl"
SOURCE = SHIPPED.read_text(encoding="utf-8")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_the_shipped_program_checks_clean():
    assert check_text(SOURCE, str(SHIPPED)) == []
    rc, out, err = run_cli(["plc", "check", str(SHIPPED)])
    assert (rc, out) == (0, "")
    assert "no problems" in err and err.count("\n") == 1


# (old text, planted text, words the message must contain); the planted line is where ``old`` starts
CORPUS = [
    ("HbOk := HbEver AND (age", "HbOk := HbEvr AND (age", "undeclared name HbEvr"),
    ("      Out1 := DINT_TO_INT(ud);", "      Out1 := ud;", "STEP 7 expects INT"),
    ("IF INT_TO_WORD(raw) = W#16#7FFF", "IF INT_TO_WORD(raw) = 16#7FFF", "WORD = INT"),
    ("raw := WORD_TO_INT(PIW260);", "raw := PIW260;", "WORD_TO_INT"),
    ("HbOk := HbEver AND (age", "HbOk := HbEver + (age", "BOOL arithmetic"),
    ("    TrigLeft := 0;\n    Out1 := 0;", "    Position := 0;\n    Out1 := 0;", "VAR_INPUT"),
    ("        HomingCentred := HomingCentred + 1;", "        HOMING_CENTRED := HomingCentred + 1;", "CONST"),
    ("    IF NOT HbOk THEN HbEver := FALSE; END_IF;", "    IF NOT HbOk THEN HbEver := FALSE;", "END_IF"),
    ("    END_WHILE;\n", "\n", "END_WHILE"),
    ("FB101.DB111();", "FB102.DB111();", "unknown block FB102"),
    ("ChainOk := (di AND", "ChainOK2 := (di AND", "no parameter ChainOK2"),
    ("EndStop1Ok := TRUE, EndStop2Ok", "EndStop1Ok := 1, EndStop2Ok", "EndStop1Ok := INT"),
    ("now := TIME_TCK();", "now := TIME_TICK();", "unknown block or function TIME_TICK"),
    ("HbSeen := DB100.Heartbeat;\n    HbOk := FALSE;", "HbSeen := WORD_TO_INT(DB100.DBW32);\n    HbOk := FALSE;",
     "DB100 has 32 bytes"),
    ("SeqSeen := DB100.CommandSeq;    //", "SeqSeen := DB100.CommandSequence;    //", "no field CommandSequence"),
    ("IN := DB104.Table1[i]", "IN := DB104.Table1[2000]", "outside 0..1999"),
    ("FB100.DB110(Startup := TRUE,", "FB100.DB110(Out1 := 0, Startup := TRUE,", "output of FB100"),
    ("FB101.DB111();", "FB101.DB110();", "no instance DB of FB101"),
    ("      HbTick := now;", "      HbTick := now", "expects ';'"),
    ("  now := TIME_TCK();", "  now := TIME_TCK(); FB101.DB111();", "compiles a source in order"),
    ("IF Startup THEN", "IF Position THEN", "condition of type INT"),
    ("  info : ARRAY[0..19] OF BYTE;\nEND_VAR\nBEGIN\n  FB101", "  info : ARRAY[0..9] OF BYTE;\nEND_VAR\nBEGIN\n  FB101",
     "20 bytes"),
    ("    END_IF;\n    IF CsJob = J_VERIFY AND csDone THEN", "    IF CsJob = J_VERIFY AND csDone THEN",
     "END_IF"),
]


def _planted_line(old: str) -> int:
    assert SOURCE.count(old) >= 1, old
    return SOURCE[:SOURCE.index(old)].count("\n") + 1


@pytest.mark.parametrize("old,new,words", CORPUS, ids=[c[2] for c in CORPUS])
def test_a_planted_mistake_is_refused_at_its_line(tmp_path, old, new, words):
    line = _planted_line(old)
    if old.startswith("    END_"):  # a closer removed: the message names the construct left open
        line = _opener_line(old, line)
    path = tmp_path / "wrong.scl"
    path.write_text(SOURCE.replace(old, new, 1), encoding="utf-8")
    rc, out, _ = run_cli(["plc", "check", str(path)])
    assert rc == 1, out
    lines = out.splitlines()
    assert lines and all(s.startswith(f"{path}:") for s in lines), out
    named = [s for s in lines if s.startswith(f"{path}:{line}:") or f"line {line}" in s]
    assert named, f"line {line} not named in:\n{out}"
    assert any(words in s for s in named), out


def _opener_line(old: str, closer_line: int) -> int:
    """The line of the construct whose closer ``old`` is (same indentation, the nearest above)."""
    word = old.split()[0][len("END_"):].rstrip(";")
    indent = len(old) - len(old.lstrip())
    lines = SOURCE.split("\n")
    for n in range(closer_line - 2, -1, -1):
        text = lines[n]
        if text.startswith(" " * indent + word + " ") and len(text) - len(text.lstrip()) == indent:
            return n + 1
    raise AssertionError(old)


def test_the_corpus_is_large_enough():
    assert len(CORPUS) >= 12


def test_a_missing_file_a_folder_and_a_binary_file_exit_2(tmp_path):
    rc, out, err = run_cli(["plc", "check", str(tmp_path / "none.scl")])
    assert (rc, out) == (2, "") and "none.scl" in err and err.count("\n") == 1
    rc, _, err = run_cli(["plc", "check", str(tmp_path)])
    assert rc == 2 and "folder" in err
    binary = tmp_path / "prog.scl"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    rc, _, err = run_cli(["plc", "check", str(binary)])
    assert rc == 2 and "not a UTF-8 text file" in err and "Traceback" not in err


def test_a_source_in_the_windows_code_page_is_read(tmp_path):
    path = tmp_path / "cp1252.scl"
    path.write_bytes(SOURCE.replace("// =====", "// Prüfstand =====", 1).encode("cp1252"))
    rc, out, _ = run_cli(["plc", "check", str(path)])
    assert (rc, out) == (0, "")


def test_plc_without_a_command_is_a_usage_error():
    rc, _, err = run_cli(["plc"])
    assert rc == 2 and "check" in err
