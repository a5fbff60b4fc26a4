"""A binary or non-UTF-8 file where a text file (TOML, CSV, an export) is expected is one line naming
the file and what was expected, exit 2, never "internal error: UnicodeDecodeError" (README, "Errors")."""

from __future__ import annotations

import contextlib
import io

import pytest

from rig.cli import main

PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x02\x80\x00\x00\x01\xe0\x08\x06\x00\x00\x00"


@pytest.fixture
def place(tmp_path, monkeypatch):
    (tmp_path / "paper.png").write_bytes(PNG)
    # a summary saved as Latin-1: é is 0xe9, no UTF-8
    (tmp_path / "latin1.csv").write_bytes("# Messwerte, Jänner\nfrequency_hz,command_pct,peak_bias_gain,uncertainty\n"
                                          "20,50,1.2,0.1\n".encode("latin-1"))
    (tmp_path / "png_export").mkdir()
    (tmp_path / "png_export" / "sweep.csv").write_text(
        "file,frequency_hz,command_pct,valves\nrun.txt,20,100,single\n", encoding="utf-8")
    (tmp_path / "png_export" / "run.txt").write_bytes(PNG)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RIG_CONFIG", raising=False)
    return tmp_path


def run_cli(argv: list[str]) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()


@pytest.mark.parametrize("argv,named,expected", [
    (["diagnose", "--summary", "paper.png"], "--summary paper.png", "expected a CSV of frequency_hz"),
    (["diagnose", "--summary", "latin1.csv"], "--summary latin1.csv", "expected a CSV of frequency_hz"),
    (["simulate", "--frequency", "20", "--command", "50", "--model", "paper.png"], "model overlay paper.png",
     "expected a TOML overlay"),
    (["simulate", "--frequency", "20", "--command", "50", "--config", "paper.png"], "config file paper.png",
     "expected a TOML config"),
    (["paper", "--config", "paper.png"], "config file paper.png", "expected a TOML config"),
    (["serve", "--config", "paper.png"], "config file paper.png", "expected a TOML config"),
    (["emulator", "--config", "paper.png"], "config file paper.png", "expected a TOML config"),
    (["commission", "--plc", "127.0.0.1:1", "--config", "paper.png"], "config file paper.png", "expected a TOML config"),
    (["diagnose", "--summary", "latin1.csv", "--config", "paper.png"], "config file paper.png", "expected a TOML config"),
    (["study", "envelope", "--vary", "zeta=0.1:0.3:2", "--frequencies", "20", "--commands", "50", "--out", "o.csv",
      "--config", "paper.png"], "config file paper.png", "expected a TOML config"),
])
def test_a_binary_or_non_utf8_text_file_is_one_line_naming_it_and_what_was_expected(place, argv, named, expected):
    rc, err = run_cli(argv)
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert f"error: {named}: not a UTF-8 text file (byte 0x" in err and expected in err, err
    assert "internal error" not in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["import", "png_export"], ["diagnose", "png_export"]])
def test_a_binary_export_in_a_sweep_folder_is_one_line_naming_it(place, command):
    rc, err = run_cli(command)
    lines = [line for line in err.strip().splitlines() if not line.startswith("reading ")]  # diagnose's progress log
    assert rc == 2 and len(lines) == 1, err
    assert "run.txt" in lines[0] and "internal error" not in err, err
