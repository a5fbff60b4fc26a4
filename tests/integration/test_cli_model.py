"""``rig simulate`` and ``rig paper`` as a user runs them (subprocess, real entry point)."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parents[1] / "data" / "golden" / "baseline_grid.csv"
IDEAL_HOLD = Path(__file__).parents[1] / "data" / "ideal_hold.toml"  # the spec's ideal 1 ms hold, not the SM332 stage


def rig(*args):
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=300)


def test_simulate_json_matches_golden_point():
    # the golden numbers assume the spec's ideal 1 ms hold, not config/rig.toml's SM332 output stage
    r = rig("simulate", "--frequency", "20", "--command", "100", "--json", "--set", "output_conversion_time=0")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    gold = next(row for row in csv.DictReader(open(GOLDEN)) if row["frequency_hz"] == "20" and row["command_pct"] == "100")
    assert out["runs"]["dual"]["h1_amp_mm"] == pytest.approx(float(gold["dual_h1_amp_mm"]), rel=2e-3)
    assert out["metrics"]["peak_bias_gain"] == pytest.approx(float(gold["peak_bias_gain"]), abs=2e-3)
    assert set(out["runs"]) == {"single", "dual", "ideal"}


def test_simulate_set_changes_the_result():
    r = rig("simulate", "--frequency", "20", "--command", "100", "--valves", "dual", "--set", "zeta=1.0", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert list(out["runs"]) == ["dual"] and out["set"] == {"zeta": 1.0}
    assert out["runs"]["dual"]["h1_amp_mm"] < 1.40  # 1.454 mm without the tee loss


@pytest.mark.parametrize(
    "args,needle",
    [
        (("--frequency", "7.3", "--command", "50"), "nearest that work: 7.2 Hz or 7.5 Hz"),
        (("--frequency", "20", "--command", "150"), "outside 0–100 %"),
        (("--frequency", "20", "--command", "50", "--set", "tee_bore=0.002"), "tee bore area"),
        (("--frequency", "20", "--command", "50", "--set", "nope=1"), "unknown model parameter 'nope'"),
    ],
)
def test_simulate_bad_input_is_one_clear_line(args, needle):
    r = rig("simulate", *args)
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr


def test_paper_json_and_plot(tmp_path):
    plot = tmp_path / "paper.png"
    r = rig("paper", "--json", "--plot", str(plot), "--config", str(IDEAL_HOLD))  # the golden grid's ideal hold
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)  # stdout holds only the JSON object
    assert set(out) >= {"points", "paper_comparison", "fig8_vs_frequency", "fig10_vs_command"}
    assert len(out["points"]) == 50
    gold = {(float(g["frequency_hz"]), float(g["command_pct"])): g for g in csv.DictReader(open(GOLDEN))}
    for p in out["points"]:
        g = gold[(p["frequency_hz"], p["command_pct"])]
        for key in ("amp_single_mm", "amp_dual_mm"):
            assert p[key] == pytest.approx(float(g[key]), rel=2e-3)
        for key in ("improvement", "peak_bias_gain"):
            assert p[key] == pytest.approx(float(g[key]), abs=2e-3)
    figs = {c["figure"] + " " + c["quantity"]: c for c in out["paper_comparison"]}
    assert figs["Fig. 5 gain_s range"]["paper"] == [-1.0, 1.0]
    assert figs["Fig. 10 peak bias gain"]["paper"] == [0.30, 0.46]
    imp = figs["Abstract improvement added by the second valve"]
    assert 0.5 <= imp["ours"][0] <= imp["ours"][1] <= 0.7  # the spec's headline: about 65 %, flat
    assert len(out["fig8_vs_frequency"]["frequency_hz"]) == 10 and len(out["fig10_vs_command"]["command_pct"]) == 5
    assert plot.stat().st_size > 20_000 and plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_paper_flags_its_misses_in_its_own_table():
    """Issue 24: the misses were told only in docs/model.md."""
    r = subprocess.run([sys.executable, "-m", "rig.cli", "paper"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    table = [line for line in r.stdout.split("Paper vs the two models")[1].split("\n\n")[0].splitlines()
             if line.startswith(("  Fig.", "  Abstract"))]
    assert len(table) == 4, r.stdout
    rows = {}
    for line in table:  # figure, quantity, paper, tolerance, then the baseline's and the variant's flags
        name = next(n for n in ("gain_s range", "gain_d range", "peak bias gain", "improvement") if n in line)
        flags = [f for f in ("agrees", "MISS") for _ in range(line.count(f))]
        rows[name] = (line.index("MISS") if "MISS" in line else 10**6, line.index("agrees") if "agrees" in line else 10**6, flags)
    def baseline_flag(name):
        miss_at, agree_at, _ = rows[name]
        return "MISS" if miss_at < agree_at else "agrees"
    assert baseline_flag("gain_d range") == "MISS" and baseline_flag("peak bias gain") == "MISS"
    assert baseline_flag("gain_s range") == "agrees" and baseline_flag("improvement") == "agrees"
    assert sorted(rows["gain_d range"][2]) == ["MISS", "agrees"]  # the paper variant meets it
    assert rows["gain_s range"][2] == ["agrees", "agrees"]
    assert "2 of 4 comparisons miss the paper with the baseline" in r.stdout
    assert "miss the paper with the paper variant" not in r.stdout
