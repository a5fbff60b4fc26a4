"""The commissioning report reads as the diagnosis report does (issue 24): no Python dicts, no
16-digit floats, units from the figure names, and the command line shows figures, not only PASS.
The figures are those of a real run against the emulator (tests/data/commission_report_emulator.json,
from `rig commission --plc 127.0.0.1:PORT --yes --report FILE.html` on `rig emulator --time-scale 0`)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from rig.plc.commission import CommissionReport, StageResult
from rig.plc.commission_figures import figures_line, number, value_text
from rig.report_style import CSS

DATA = Path(__file__).resolve().parents[1] / "data" / "commission_report_emulator.json"


def _report() -> CommissionReport:
    d = json.loads(DATA.read_text())
    return CommissionReport(d["plc"], d["started"], d["model"], [StageResult(**s) for s in d["stages"]])


def test_the_html_has_no_python_reprs_nor_long_floats():
    h = _report().to_html()
    text = re.sub(r"<style>.*?</style>", "", h, flags=re.S)
    assert "{'" not in text and "':" not in text and "[0, 0]" not in text
    assert not re.search(r"\d\.\d{5,}", text), re.findall(r"\d\.\d{5,}", text)[:5]
    assert CSS.strip() in h and "class='verdict'" in h  # the diagnosis report's style
    assert "trip after heartbeat stop [s]" in text and ">0.476<" in text and "0.3–0.81" in text
    assert ">1.000<" in text  # the valves' gain against the model (0.9999016...), to 3 decimals


def test_the_command_line_summary_gives_figures():
    watchdog = next(s for s in _report().stages if s.name == "watchdog")
    assert figures_line(watchdog.figures) == "trip after heartbeat stop 0.476 s · window 0.3–0.81 s · outputs after 0, 0"
    estop = next(s for s in _report().stages if s.name == "estop")
    assert "write min 0.289, median 0.334, max 3.6 ms" in figures_line(estop.figures)


def test_numbers_are_rounded_to_what_they_mean():
    assert number(0.9999016498317285, "gain_vs_model") == "1.000"
    assert number(0.0089923337599771, "phase_vs_model_deg") == "0.01"
    assert number(3.597, "max") == "3.6" and number(45.3, "x") == "45.3" and number(2.5e-7, "x") == "2.5e-07"
    assert value_text(True) == "yes" and value_text([0.3, 0.81], "window_s") == "0.3–0.81"
