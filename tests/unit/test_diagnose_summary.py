"""rig diagnose --summary (issue 30): a few peak bias gains from a paper's figures."""

from pathlib import Path

import pytest

from rig.diagnose.summary import SummaryRow, diagnose_summary, load_summary, predict
from rig.errors import ConfigError
from rig.model import load_params

SHIPPED = Path(__file__).resolve().parents[2] / "docs" / "data" / "paper_measured_bias_gain.csv"
BASE = load_params()


def test_the_shipped_paper_figures_load():
    rows = load_summary(SHIPPED)
    assert [(r.frequency_hz, r.command_pct) for r in rows] == [(5, 100), (50, 100), (20, 20), (20, 100)]
    assert all(r.uncertainty > 0 and r.source for r in rows)


@pytest.mark.parametrize("text,needle", [
    ("frequency_hz,command_pct,peak_bias_gain\n5,100,0.3\n", "missing column(s) uncertainty"),
    ("frequency_hz,command_pct,peak_bias_gain,uncertainty\n5,100,x,0.1\n20,20,0.2,0.1\n", "line 2: peak_bias_gain = 'x'"),
    ("# c\nfrequency_hz,command_pct,peak_bias_gain,uncertainty\n5,100,0.3,0\n20,20,0.2,0.1\n", "line 3: uncertainty must be > 0"),
    ("frequency_hz,command_pct,peak_bias_gain,uncertainty\n5,140,0.3,0.1\n20,20,0.2,0.1\n", "command_pct in (0, 100]"),
    ("frequency_hz,command_pct,peak_bias_gain,uncertainty\n5,100,0.3,0.1\n", "at least 2"),
])
def test_bad_summary_files_are_one_clear_error(tmp_path, text, needle):
    f = tmp_path / "s.csv"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_summary(f)
    assert needle in str(err.value) and str(f) in str(err.value)


def test_recovers_a_hidden_valve_mismatch_and_rules_out_the_baseline():
    pts = [(20.0, 20.0), (20.0, 60.0), (20.0, 100.0)]
    truth = BASE.with_updates(valve2_gain_ratio=0.8)
    rows0 = [SummaryRow(f, c, 0.0, 0.01) for f, c in pts]
    pred, cav = predict(truth, rows0)
    assert not cav
    rows = [SummaryRow(f, c, float(v), 0.01) for (f, c), v in zip(pts, pred)]
    d = diagnose_summary(rows, BASE, hypotheses=["valve_mismatch", "junction_loss"], visibility_check=False)
    assert d["verdict"] == "explained" and d["best"] == "valve_mismatch"
    g2, s = d["best_parameters"]["valve2_gain_ratio"], d["best_sigma"]["valve2_gain_ratio"]
    assert abs(g2 - 0.8) < 0.01 and 0 < s < 0.05
    assert "none" in d["ruled_out"] and "junction_loss" in d["ruled_out"]
