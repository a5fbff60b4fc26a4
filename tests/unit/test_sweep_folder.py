"""Sweep folders: sweep.csv, the write/read round trip, per-point metrics, incomplete points, `rig import`."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from rig.cli import main
from rig.model.metrics import point_metrics
from rig.vibxpert.errors import ExportFormatError, SweepFolderError
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import (
    MANIFEST,
    SweepRun,
    parse_manifest,
    point_reports,
    read_sweep,
    run_duration_s,
    run_harmonics,
    write_sweep,
)

RATE = 2560.0


def synthetic_record(f: float, amp_m: float, phase: float, periods: int = 8, unit: str = "g", delay_s: float = 0.0,
                     harmonic2: float = 0.0, seed: int = 0) -> ExportRecord:
    """Acceleration of x(t) = amp sin(ωt + phase) + harmonic2·amp sin(2ωt), sampled from the trigger."""
    duration = run_duration_s(f, periods)
    n = int(round((duration - delay_s) * RATE)) + 1
    t = delay_s + np.arange(n) / RATE
    w = 2 * np.pi * f
    a = -(w**2) * amp_m * np.sin(w * t + phase) - (2 * w) ** 2 * harmonic2 * amp_m * np.sin(2 * w * t)
    a = a + np.random.default_rng(seed).normal(scale=1e-9, size=n)
    return ExportRecord("acceleration", unit, RATE, a, trigger_delay_s=delay_s,
                        metadata={"Device": "VIB 5.325;SN 54-0417", "Comment": f"f={f:g} Hz"})


def make_runs(points=((5.0, 20.0), (20.0, 100.0), (30.0, 60.0))) -> list[SweepRun]:
    runs = []
    k = 0
    for f, c in points:
        for valves, amp in (("single", 1e-3 * c / 100), ("dual", 1.8e-3 * c / 100)):
            k += 1
            rec = synthetic_record(f, amp, 0.3 if valves == "dual" else 0.1, harmonic2=0.05, seed=k,
                                   unit="g" if k % 2 else "m/s²", delay_s=0.0 if k % 3 else 0.5e-3)
            runs.append(SweepRun(f"{k:04d}_f{f:g}_c{c:g}_{valves}.txt", f, c, valves, 8, rec))
    return runs


def test_write_then_read_gives_the_same_data(tmp_path):
    runs = make_runs()
    runs[2] = SweepRun(runs[2].file, runs[2].frequency_hz, runs[2].command_pct, "single", 10,
                       synthetic_record(20.0, 2e-4, 0.2, periods=10))
    manifest = write_sweep(tmp_path / "sw", runs, decimal=",")
    assert manifest.name == MANIFEST
    assert not list((tmp_path / "sw").glob(".*")), "no temporary files left behind"
    back = read_sweep(tmp_path / "sw")
    assert back.unlisted == ()
    assert [(r.file, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in back.runs] == [
        (r.file, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in runs
    ]
    for a, b in zip(runs, back.runs):
        ra, rb = a.record, b.record
        assert (rb.quantity, rb.unit, rb.sample_rate_hz) == (ra.quantity, ra.unit, ra.sample_rate_hz)
        assert rb.trigger_delay_s == pytest.approx(ra.trigger_delay_s, rel=1e-15, abs=1e-18)
        # 17 significant digits: the same doubles (to one rounding of the unit scale)
        np.testing.assert_allclose(rb.values, ra.values, rtol=2 * np.finfo(float).eps, atol=0)
        for key, value in ra.metadata.items():
            assert rb.metadata[key] == value
    # and writing what was read gives the same files again
    write_sweep(tmp_path / "again", back.runs, decimal=",")
    for r in runs:
        assert (tmp_path / "again" / r.file).read_bytes() == (tmp_path / "sw" / r.file).read_bytes()
    assert (tmp_path / "again" / MANIFEST).read_bytes() == manifest.read_bytes()


def test_manifest_layout_matches_spec(tmp_path):
    runs = make_runs(((5.0, 20.0),))
    write_sweep(tmp_path, runs)
    assert (tmp_path / MANIFEST).read_text().splitlines() == [
        "file,frequency_hz,command_pct,valves",
        "0001_f5_c20_single.txt,5,20,single",
        "0002_f5_c20_dual.txt,5,20,dual",
    ]


def test_point_metrics_from_records(tmp_path):
    runs = make_runs()
    write_sweep(tmp_path, runs)
    reports = point_reports(read_sweep(tmp_path))
    assert [(r.frequency_hz, r.command_pct, r.complete) for r in reports] == [
        (5.0, 20.0, True), (20.0, 100.0, True), (30.0, 60.0, True)]
    for rep, (s, d) in zip(reports, zip(runs[0::2], runs[1::2])):
        # the same numbers as the model's metrics on the records' own harmonics
        expect = point_metrics(run_harmonics(s), run_harmonics(d))
        assert rep.metrics.summary() == pytest.approx(expect.summary(), rel=1e-9)
        # and the amplitudes are the synthetic ones: x has a 5 % second harmonic, so
        # a(x̃) differs slightly from harmonic 1; check harmonic 1 exactly instead
        h = run_harmonics(rep.single)
        assert h.amplitude(1) == pytest.approx(1e-3 * rep.command_pct / 100, rel=1e-5)
        assert h.amplitude(2) == pytest.approx(0.05e-3 * rep.command_pct / 100, rel=1e-4)


def test_run_duration():
    assert run_duration_s(5.0, 8) == pytest.approx(1.6)
    assert run_duration_s(30.0, 8) == pytest.approx(0.267)  # round(266.67) samples of 1 ms
    assert run_duration_s(30.0, 8, plc_period=2e-3) == pytest.approx(0.266)


def test_incomplete_point_is_reported_not_dropped(tmp_path):
    runs = make_runs()
    del runs[3]  # the dual run of 20 Hz / 100 %
    write_sweep(tmp_path, runs)
    reports = point_reports(read_sweep(tmp_path))
    assert len(reports) == 3
    inc = [r for r in reports if not r.complete]
    assert len(inc) == 1 and inc[0].frequency_hz == 20.0 and inc[0].missing == ("dual",)
    assert inc[0].metrics is None and inc[0].single is not None


def test_record_too_short_for_the_analysis_window(tmp_path):
    runs = make_runs(((20.0, 100.0),))
    rec = runs[0].record
    short = ExportRecord(rec.quantity, rec.unit, rec.sample_rate_hz, rec.values[: rec.values.size // 2],
                         metadata=rec.metadata)
    runs[0] = SweepRun(runs[0].file, 20.0, 100.0, "single", 8, short)
    write_sweep(tmp_path, runs)
    with pytest.raises(SweepFolderError) as ei:
        point_reports(read_sweep(tmp_path))
    assert runs[0].file in str(ei.value) and "analysis window" in str(ei.value)


MANIFEST_ERRORS = [
    ("", 1, "empty"),
    ("file,frequency_hz,command_pct\n", 1, "no 'valves' column"),
    ("file,frequency_hz,command_pct,valves,gain\n", 1, "unknown column 'gain'"),
    ("file,frequency_hz,command_pct,valves\n", 1, "lists no runs"),
    ("file,frequency_hz,command_pct,valves\na.txt,5,20\n", 2, "3 fields"),
    ("file,frequency_hz,command_pct,valves\na.txt,five,20,single\n", 2, "'five' is not a number"),
    ("file,frequency_hz,command_pct,valves\na.txt,-5,20,single\n", 2, "must be positive"),
    ("file,frequency_hz,command_pct,valves\na.txt,nan,20,single\n", 2, "not a finite number"),
    ("file,frequency_hz,command_pct,valves\na.txt,5,120,single\n", 2, "outside 0–100"),
    ("file,frequency_hz,command_pct,valves\na.txt,5,20,triple\n", 2, "'triple' is not 'single' or 'dual'"),
    ("file,frequency_hz,command_pct,valves\n../a.txt,5,20,single\n", 2, "plain name"),
    ("file,frequency_hz,command_pct,valves,periods\na.txt,5,20,single,4\n", 2, "settling"),
    ("file,frequency_hz,command_pct,valves,periods\na.txt,5,20,single,8.5\n", 2, "not a whole number"),
    ("file,frequency_hz,command_pct,valves,periods\na.txt,5,20,single,1\u00b2\n", 2, "not a whole number"),  # '²' passes isdigit
    ("file,frequency_hz,command_pct,valves,periods\na.txt,5,20,single,\u0664\u0665\n", 2, "not a whole number"),  # Arabic-Indic 45
    ("file,frequency_hz,command_pct,valves,periods\na.txt,5,20,single," + "9" * 5000 + "\n", 2, "not a whole number"),
    ("file,frequency_hz,command_pct,valves\na.txt,5,20,single\na.txt,5,20,dual\n", 3, "listed twice"),
    ("file,frequency_hz,command_pct,valves\na.txt,5,20,single\nb.txt,5,20,single\n", 3, "second single run"),
]


@pytest.mark.parametrize("text,line,words", MANIFEST_ERRORS)
def test_manifest_errors(text, line, words):
    with pytest.raises(SweepFolderError) as ei:
        parse_manifest(text, "x/sweep.csv")
    assert ei.value.file == "x/sweep.csv" and ei.value.line == line
    assert words in str(ei.value)


def test_manifest_tolerates_bom_crlf_and_periods(tmp_path):
    (tmp_path / MANIFEST).write_bytes(
        b"\xef\xbb\xbffile,frequency_hz,command_pct,valves,periods\r\n"
        b"a.txt,5,20,Single,\r\nb.txt,5,20,dual,12\r\n\r\n"
    )
    from rig.vibxpert.sweep_folder import read_manifest

    runs = read_manifest(tmp_path)
    assert [(r.file, r.valves, r.periods) for r in runs] == [("a.txt", "single", 8), ("b.txt", "dual", 12)]


def test_folder_errors_are_collected(tmp_path):
    runs = make_runs()
    write_sweep(tmp_path, runs)
    (tmp_path / runs[1].file).unlink()
    bad = tmp_path / runs[4].file
    bad.write_bytes(bad.read_bytes().replace(b"Unit;g", b"Unit;furlong"))
    with pytest.raises(SweepFolderError) as ei:
        read_sweep(tmp_path)
    err = ei.value
    assert len(err.errors) == 2
    assert "2 problems" in str(err)
    assert f"lists {runs[1].file!r}, which is not in the folder" in str(err)
    assert isinstance(err.errors[1], ExportFormatError) and "furlong" in str(err.errors[1])


def test_unlisted_files_are_reported(tmp_path):
    write_sweep(tmp_path, make_runs(((5.0, 20.0),)))
    (tmp_path / "stray.txt").write_text("x")
    assert read_sweep(tmp_path).unlisted == ("stray.txt",)


# --------------------------------------------------------------------------- rig import


def test_cli_import_prints_the_point_table(tmp_path, capsys):
    runs = make_runs()
    del runs[3]
    write_sweep(tmp_path, runs)
    assert main(["import", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert "5 runs, 3 points (2 complete)" in lines[0]
    assert "improvement" in lines[1] and "peak bias gain" in lines[1]
    rows = lines[3:]
    assert len(rows) == 3
    reports = point_reports(read_sweep(tmp_path))
    m = reports[0].metrics
    cells = rows[0].split()
    assert cells[:4] == ["5", "20", "yes", "yes"]
    assert float(cells[4]) == pytest.approx(m.amp_single_mm, abs=1e-4)
    assert float(cells[5]) == pytest.approx(m.amp_dual_mm, abs=1e-4)
    assert float(cells[6]) == pytest.approx(m.improvement * 100, abs=0.01)
    assert float(cells[7]) == pytest.approx(m.peak_bias_gain, abs=1e-4)
    assert rows[1].split()[:4] == ["20", "100", "yes", "MISSING"] and "incomplete" in rows[1]
    assert "1 point(s) are incomplete" in err
    assert main(["import", str(tmp_path), "--require-complete"]) == 1


def test_cli_import_bad_folder_is_a_clean_error(tmp_path, capsys):
    runs = make_runs(((5.0, 20.0),))
    write_sweep(tmp_path, runs)
    f = tmp_path / runs[0].file
    f.write_bytes(f.read_bytes().replace(b"Samples;", b"Samples;1"))
    assert main(["import", str(tmp_path)]) == 2
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    assert err.startswith("rig import: error: ") and runs[0].file in err and "line 7:" in err and "Samples says 14097" in err
    shutil.rmtree(tmp_path)
    assert main(["import", str(tmp_path)]) == 2
    assert f"no such folder: {tmp_path}" in capsys.readouterr().err  # gone, not a file where a folder should be
