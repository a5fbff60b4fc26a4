"""``rig study envelope`` / ``rig study sensitivity`` on the local executor: results against the
golden grid, output files, reports, progress, and one-line errors (exit 2) for bad specs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from rig.cli import main
from rig.study.table_out import read_table

GOLDEN = Path(__file__).parents[1] / "data" / "golden" / "baseline_grid.csv"


def _golden(f: float, c: float) -> dict:
    for r in csv.DictReader(open(GOLDEN)):
        if float(r["frequency_hz"]) == f and float(r["command_pct"]) == c:
            return {k: float(v) for k, v in r.items()}
    raise KeyError((f, c))


def test_envelope_rows_meet_the_golden_grid_at_the_paper_rig(tmp_path, capsys):
    out, report = tmp_path / "env.csv", tmp_path / "env.html"
    rc = main(["study", "envelope", "--set", "output_conversion_time=0",  # the golden grid's ideal 1 ms hold
               "--vary", "tee_bore=2.5e-3,3.5e-3", "--vary", "mass=10,14",
               "--frequencies", "20,50", "--commands", "100", "--out", str(out), "--report", str(report),
               "--threshold", "30"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "envelope: 16/16 runs" in err and "ETA" in err
    cols, rows = read_table(out)
    assert cols == ["tee_bore", "mass", "frequency_hz", "command_pct", "amp_single_mm", "amp_dual_mm", "improvement",
                    "peak_bias_gain", "bias_gain_max", "bias_gain_min", "reachable_single_mm", "reachable_dual_mm",
                    "status"]
    assert len(rows) == 2 * 2 * 2 and all(r[-1] == "ok" for r in rows)
    by = {(r[0], r[1], r[2]): dict(zip(cols, r)) for r in rows}
    for f in (20.0, 50.0):  # the paper's rig is one grid point: the golden grid (an independent solver)
        gold, row = _golden(f, 100.0), by[(2.5e-3, 10.0, f)]
        for k in ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain"):
            assert row[k] == pytest.approx(gold[k], rel=2e-3), (f, k)
        # the reachable amplitude (issue 29) is the harmonic-1 amplitude at 100 % command
        assert row["reachable_single_mm"] == pytest.approx(gold["single_h1_amp_mm"], rel=2e-3)
        assert row["reachable_dual_mm"] == pytest.approx(gold["dual_h1_amp_mm"], rel=2e-3)
    # a wider tee bore sinks less flow: the second valve adds more, the bias gain is smaller
    for f in (20.0, 50.0):
        assert by[(3.5e-3, 10.0, f)]["improvement"] > by[(2.5e-3, 10.0, f)]["improvement"]
        assert by[(3.5e-3, 10.0, f)]["peak_bias_gain"] < by[(2.5e-3, 10.0, f)]["peak_bias_gain"]
    page = report.read_text()
    assert ("improvement ≥ 30 %" in page or "improvement \\u2265 30 %" in page) and "Plotly.newPlot" in page
    assert "<script src=\"http" not in page and "cdn.plot.ly" not in page.split("</head>")[0]  # offline


def test_sensitivity_morris_writes_indices_with_their_intervals(tmp_path):
    out, report = tmp_path / "m.csv", tmp_path / "m.html"
    rc = main(["study", "sensitivity", "--vary", "tee_bore=2.5e-3:4e-3", "--vary", "g_s=0.5:2", "--at", "50:100",
               "--samples", "4", "--method", "morris", "--out", str(out), "--report", str(report)])
    assert rc == 0
    cols, rows = read_table(out)
    assert cols[:5] == ["method", "frequency_hz", "command_pct", "output", "parameter"]
    assert {"mu_star", "mu_star_conf", "sigma"} <= set(cols)
    by = {(r[3], r[4]): dict(zip(cols, r)) for r in rows}
    assert set(by) == {(o, p) for o in ("peak_bias_gain", "improvement") for p in ("tee_bore", "sensor_gain")}
    for o in ("peak_bias_gain", "improvement"):
        assert by[(o, "sensor_gain")]["mu_star"] < 1e-9 < by[(o, "tee_bore")]["mu_star"]
        assert by[(o, "tee_bore")]["runs"] == 4 * 3 * 2
    assert "μ*" in report.read_text()


def test_parquet_by_suffix_or_a_clear_error(tmp_path, capsys):
    out = tmp_path / "env.parquet"
    rc = main(["study", "envelope", "--vary", "mass=10,12", "--frequencies", "50", "--commands", "100", "--out", str(out)])
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        assert rc == 2 and "pyarrow" in capsys.readouterr().err and not out.exists()
    else:
        assert rc == 0
        cols, rows = read_table(out)
        assert cols[0] == "mass" and [r[0] for r in rows] == [10.0, 12.0]


BAD = [
    (["envelope", "--vary", "tee_bor=1:2:3"], "unknown model parameter 'tee_bor'"),
    (["envelope", "--vary", "mass=10:20:0"], "the range is empty"),
    (["envelope", "--vary", "mass=10:10:4"], "is empty"),
    (["envelope", "--vary", "mass=20:10:4"], "below LO"),
    (["envelope", "--vary", "mass=10:x:4"], "'x' is not a number"),
    (["envelope", "--vary", "mass=10:20:3", "--vary", "m=1,2"], "mass is varied twice"),
    (["envelope", "--vary", "tee_bore=1.5e-3:4e-3:6"], "the model rejects tee_bore=0.0015"),
    (["envelope", "--vary", "mass=-1,10"], "--vary 'mass=-1,10': mass is in kg; -1 is outside 0.01–1e4"),
    (["envelope", "--vary", "mass=10,20", "--frequencies", "0"], "--frequencies"),
    (["envelope", "--vary", "mass=10,20", "--commands", "150"], "outside (0, 100]"),
    (["envelope", "--vary", "mass=10,20", "--out", "x.txt"], "must end in .csv or .parquet"),
    (["envelope", "--vary", "mass=10,20", "--out", "/nonexistent/x.csv"], "does not exist"),
    (["envelope", "--vary", "mass=10,20", "--axes", "mass,bogus"], "--axes 'bogus'"),
    (["sensitivity", "--vary", "mass=10:10"], "is empty"),
    (["sensitivity", "--vary", "mass=10:20", "--samples", "12"], "power of 2"),
    (["sensitivity", "--vary", "mass=10:20", "--at", "20"], "expected FREQUENCY_HZ:COMMAND_PCT"),
    (["sensitivity", "--vary", "tee_bore=1e-3:3e-3"], "the model rejects tee_bore="),
]
# It tries to connect: tests/integration/test_study_unreachable.py runs it.
UNREACHABLE = (["envelope", "--vary", "mass=10,20", "--cluster", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler")


@pytest.mark.parametrize("args,needle", BAD, ids=[n for _, n in BAD])
def test_bad_specs_are_one_clear_line_and_exit_2(args, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("RIG_DASK_SCHEDULER", raising=False)
    full = ["study", *args]
    defaults = {"envelope": ["--frequencies", "50", "--commands", "100"],
                "sensitivity": ["--at", "50:100", "--samples", "8"]}[args[0]]
    for opt, val in zip(defaults[::2], defaults[1::2]):
        if opt not in args:
            full += [opt, val]
    if "--out" not in args:
        full += ["--out", str(tmp_path / "o.csv")]
    if "--cluster" in args:
        monkeypatch.setattr("rig.model.executor.CONNECT_TIMEOUT_S", 1.0)
    rc = main(full)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert needle in err, err
    assert len(err.splitlines()) == 1 and err.startswith("rig study: error:")
    assert not (tmp_path / "o.csv").exists()
