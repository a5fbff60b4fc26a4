"""``rig diagnose`` on the practice data, its JSON contract, report and errors (issues 7 and 16).

The practice sweeps (tests/data, made by an independent implementation of the
spec) must give ``agrees`` (practice_none) and ``junction_loss`` with zeta = 0.35
inside a narrow interval (practice_junction). Hidden effects on the emulated
rig are in tests/integration/test_diagnose_hidden.py.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import main
from tests.sweep_factory import emulator_sweep, grid

# The practice sweeps come from an independent implementation of the spec, whose 1 ms hold is ideal:
# they are diagnosed against that model, not the fitted SM332's output stage of config/rig.toml.
IDEAL_HOLD = Path(__file__).parents[1] / "data" / "ideal_hold.toml"

REQUIRED_KEYS = {"verdict", "cause", "causes", "ambiguous", "outliers", "next_experiment", "parameters", "interval",
                 "baseline_error", "extended_error", "gain", "candidates", "signatures", "unexplained", "decision"}


@pytest.fixture(scope="session")
def diagnosed(practice_dir):
    """``diagnosed(name) -> dict``: the --json output of ``rig diagnose`` on a practice sweep."""
    cache: dict = {}

    def get(key: str) -> dict:
        if key not in cache:
            rc, out, err = run_cli([str(practice_dir(key)), "--json", "--config", str(IDEAL_HOLD)])
            assert rc == 0, err
            cache[key] = json.loads(out)
        return cache[key]

    return get


def run_cli(args: list[str]) -> tuple[int, str, str]:
    """``rig diagnose ARGS`` in this process (the compiled model stays loaded); (exit code, stdout, stderr)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["diagnose", *args])
    return rc, out.getvalue(), err.getvalue()


def _explain(d: dict) -> str:
    lines = [f"verdict {d['verdict']}: {d['decision']['rule']}"]
    for c in d["candidates"]:
        lines.append(f"  {c['cause']:18s} value {c['value']} validated {c['validated_error']} reduction {c['validated_reduction_pct']}")
    return "\n".join(lines)


def test_practice_none_agrees(diagnosed):
    d = diagnosed("practice_none")
    assert REQUIRED_KEYS <= set(d)
    assert d["verdict"] == "agrees", _explain(d)
    assert d["cause"] == "none" and d["causes"] == [] and d["outliers"] == []
    assert d["decision"]["baseline_within_accuracy"] is True
    assert d["baseline_error"]["amplitude_pct_max"] < 0.5 and d["baseline_error"]["phase_deg_max"] < 0.5


def test_practice_junction_is_junction_loss(diagnosed):
    d = diagnosed("practice_junction")
    assert d["verdict"] == "explained", _explain(d)
    assert [c["cause"] for c in d["causes"]] == ["junction_loss"] and d["cause"] == "junction_loss"
    lo, hi = d["causes"][0]["interval"]["junction_loss"]
    assert lo <= 0.35 <= hi, (lo, hi)
    assert hi - lo < 0.2  # an interval as wide as the search range would hold 0.35 trivially
    assert d["interval"]["junction_loss"] == [lo, hi]  # the flat view old clients read


def test_json_holds_signatures_gain_candidates_and_the_fit_check(diagnosed):
    d = diagnosed("practice_junction")
    sig = d["signatures"]
    assert len(sig["runs"]) == 36 and len(sig["points"]) == 18
    assert set(sig["by_frequency"]) == {"single", "dual"}
    assert "after_fit" in sig
    names = {c["cause"] for c in d["candidates"]}
    assert {"junction_loss", "measurement_delay", "external_load", "tank_pressure", "supply_pressure"} <= names
    assert [c for c in d["candidates"] if c["status"] == "selected"][0]["cause"] == "junction_loss"
    g = d["gain"]
    assert len(g["per_point"]) == 18 and g["error_reduction_pct"] > 90
    assert g["peak_bias_gain"]["after_rms"] < g["peak_bias_gain"]["before_rms"]
    fc = d["decision"]["fit_check"]
    assert fc["ratio"] <= fc["limit"] and d["decision"]["worsened_metrics"] == []
    # The chain's noise is measured from the records: phase and amplitude on the same footing.
    noise = d["decision"]["noise"]
    assert 0 < noise["median_sigma_amplitude_pct"] < 0.2 and 0 < noise["median_sigma_phase_deg"] < 0.2


def test_cli_json_stdout_and_html_report(practice_dir, tmp_path):
    """A separate process: stdout holds only the JSON; the report is standalone HTML naming the cause."""
    folder = practice_dir("practice_junction")
    report = tmp_path / "report.html"
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli", "diagnose", str(folder), "--json", "--report", str(report),
         "--config", str(IDEAL_HOLD)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)  # nothing else on stdout
    assert d["cause"] == "junction_loss"
    text = report.read_text(encoding="utf-8")
    # Offline: no element loads anything (script src, link href, img src); plotly.js is inlined.
    assert _external_resources(text) == []
    assert "Plotly.newPlot" in text and len(text) > 1_000_000
    assert "Verdict: explained" in text and "junction_loss" in text
    assert "Signature table" in text and "Discrepancy against frequency" in text


def _external_resources(text: str) -> list[str]:
    from html.parser import HTMLParser

    found: list[str] = []

    class P(HTMLParser):
        def handle_starttag(self, tag, attrs):
            for k, v in attrs:
                if k in ("src", "href") and tag in ("script", "link", "img", "iframe"):
                    found.append(f"<{tag} {k}={v}>")

    P().feed(text)
    return found


def _copy(folder: Path, dest: Path, drop=lambda row: False) -> Path:
    shutil.copytree(folder, dest)
    lines = (dest / "sweep.csv").read_text().splitlines()
    (dest / "sweep.csv").write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if not drop(ln)]) + "\n")
    return dest


def test_unusable_data_is_a_clear_error(tmp_path):
    folder = emulator_sweep(tmp_path / "small", {}, 1, points=grid(frequencies=(5, 10, 20), commands=(20, 60)))
    rc, out, err = run_cli([str(tmp_path / "missing"), "--json"])
    assert rc == 2 and out == "" and "missing" in err
    incomplete = _copy(folder, tmp_path / "incomplete", drop=lambda ln: ln.endswith("_f20_c60_dual.txt,20,60,dual"))
    rc, out, err = run_cli([str(incomplete), "--json"])
    assert rc == 2 and out == ""
    assert "incomplete" in err and "20 Hz/60 %" in err
    two_freqs = _copy(folder, tmp_path / "two_freqs", drop=lambda ln: not (",5," in ln or ",10," in ln))
    rc, out, err = run_cli([str(two_freqs), "--json"])
    assert rc == 2 and "at least 3" in err
