"""The diagnosis finds an effect hidden in a sweep (issue 7).

Each sweep is measured on the emulated PLC + rig + VIBXPERT (rig/sim)
with one §6 extension at a seeded random magnitude that the diagnosis is not
told; ``rig diagnose`` must name the cause, and the true value must lie in the
reported 95 % interval. Set RIG_DIAGNOSE_SEED to draw other magnitudes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import main
from tests.sweep_factory import MAGNITUDES, draw_cause, make_sweep

SEED = int(os.environ.get("RIG_DIAGNOSE_SEED", "7"))
CAUSES = ["none", *MAGNITUDES]
REQUIRED_KEYS = {"cause", "parameters", "interval", "baseline_error", "extended_error", "gain", "candidates", "signatures"}


@pytest.fixture(scope="session")
def hidden_sweep(tmp_path_factory):
    """``hidden_sweep(cause) -> (folder, HiddenCause)``, generated once per session."""
    cache: dict = {}

    def get(cause: str):
        if cause not in cache:
            seed = SEED * 100 + CAUSES.index(cause)
            hidden = draw_cause(cause, seed)
            folder = tmp_path_factory.mktemp(f"sweep_{cause}_") / "sweep"
            make_sweep(folder, hidden, seed, backend="emulator")
            cache[cause] = (folder, hidden)
        return cache[cause]

    return get


@pytest.fixture(scope="session")
def diagnosed(hidden_sweep, practice_dir):
    """``diagnosed(key) -> dict``: the --json output of ``rig diagnose`` on a hidden-cause or practice sweep."""
    cache: dict = {}

    def get(key: str) -> dict:
        if key not in cache:
            folder = practice_dir(key) if key.startswith("practice_") else hidden_sweep(key)[0]
            rc, out, err = run_cli([str(folder), "--json"])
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
    lines = [f"cause {d['cause']}: {d['decision']['rule']}"]
    for c in d["candidates"]:
        lines.append(f"  {c['cause']:15s} value {c['value']} interval {c['interval']} validated {c['validated_error']} "
                     f"reduction {c['validated_reduction_pct']}")
    return "\n".join(lines)


@pytest.mark.parametrize("cause", CAUSES)
def test_finds_the_hidden_cause(cause, hidden_sweep, diagnosed):
    _, hidden = hidden_sweep(cause)
    d = diagnosed(cause)
    assert REQUIRED_KEYS <= set(d)
    assert d["cause"] == cause, f"hidden {hidden}\n{_explain(d)}"
    assert {c["cause"] for c in d["candidates"]} == set(MAGNITUDES)
    if cause == "none":
        assert d["parameters"] == {} and d["interval"] == {}
        return
    assert set(d["parameters"]) == {hidden.field}
    lo, hi = d["interval"][hidden.field]
    assert lo <= hidden.value <= hi, f"true {hidden.field} = {hidden.value:.6g} outside [{lo:.6g}, {hi:.6g}]\n{_explain(d)}"
    assert lo <= d["parameters"][hidden.field] <= hi
    assert d["gain"]["error_reduction_pct"] >= 30.0
    # The extended model must reproduce the measurement better than the baseline on the
    # metrics the engineers read, not only on the fit's own residual.
    amp = d["gain"]["amplitude_pct"]
    assert amp["after_rms"] < amp["before_rms"] or d["gain"]["phase_deg"]["after_rms"] < d["gain"]["phase_deg"]["before_rms"]


def test_practice_none_is_none(diagnosed):
    d = diagnosed("practice_none")
    assert d["cause"] == "none", _explain(d)
    assert d["decision"]["baseline_within_accuracy"] is True
    assert d["baseline_error"]["amplitude_pct_max"] < 0.5 and d["baseline_error"]["phase_deg_max"] < 0.5


def test_practice_junction_is_junction_loss(diagnosed):
    d = diagnosed("practice_junction")
    assert d["cause"] == "junction_loss", _explain(d)
    lo, hi = d["interval"]["junction_loss"]
    assert lo <= 0.35 <= hi, (lo, hi)
    # An interval as wide as the search range would hold 0.35 trivially.
    assert hi - lo < 0.2
    runner_up = next(c for c in d["candidates"] if c["status"] == "runner-up")
    assert runner_up["reason"]


def test_json_holds_signatures_gain_and_candidates(diagnosed):
    d = diagnosed("valve_mismatch")
    sig = d["signatures"]
    assert len(sig["runs"]) == 36 and len(sig["points"]) == 18
    dual = [r["amplitude_pct"] for r in sig["runs"] if r["valves"] == "dual"]
    single = [r["amplitude_pct"] for r in sig["runs"] if r["valves"] == "single"]
    # valve_mismatch's signature: a deficit in dual runs only.
    assert max(abs(x) for x in single) < 0.5 < min(abs(x) for x in dual)
    assert set(sig["by_frequency"]) == {"single", "dual"}
    for c in d["candidates"]:
        assert {"value", "interval", "validated_error", "aic", "bic", "status", "reason"} <= set(c)
    statuses = [c["status"] for c in d["candidates"]]
    assert statuses.count("selected") == 1 and statuses.count("runner-up") == 1
    g = d["gain"]
    assert len(g["per_point"]) == 18
    assert {"amplitude_pct", "phase_deg", "peak_bias_gain", "error_reduction_pct"} <= set(g)
    assert g["peak_bias_gain"]["after_rms"] < g["peak_bias_gain"]["before_rms"]


def test_cli_json_stdout_and_html_report(hidden_sweep, tmp_path):
    """A separate process: stdout holds only the JSON; the report is standalone HTML naming the cause."""
    folder, hidden = hidden_sweep("junction_loss")
    report = tmp_path / "report.html"
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli", "diagnose", str(folder), "--json", "--report", str(report)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)  # nothing else on stdout
    assert d["cause"] == "junction_loss"
    text = report.read_text(encoding="utf-8")
    # Offline: no element loads anything (script src, link href, img src); plotly.js is inlined.
    assert _external_resources(text) == []
    assert "Plotly.newPlot" in text and len(text) > 1_000_000
    assert "The cause is junction_loss" in text
    assert "Signature table" in text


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


def test_unusable_data_is_a_clear_error(hidden_sweep, tmp_path):
    folder, _ = hidden_sweep("none")
    rc, out, err = run_cli([str(tmp_path / "missing"), "--json"])
    assert rc == 2 and out == "" and "missing" in err
    incomplete = _copy(folder, tmp_path / "incomplete", drop=lambda ln: ln.endswith("f20_c60_dual.txt,20,60,dual"))
    rc, out, err = run_cli([str(incomplete), "--json"])
    assert rc == 2 and out == ""
    assert "incomplete" in err and "20 Hz/60 %" in err
    two_freqs = _copy(folder, tmp_path / "two_freqs", drop=lambda ln: not (",5," in ln or ",10," in ln))
    rc, out, err = run_cli([str(two_freqs), "--json"])
    assert rc == 2 and "at least 3" in err
