"""The two practice sweeps (made outside this project): import, and agreement with the baseline model."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from rig.model import load_params, run_spec, simulate_batch
from rig.vibxpert.sweep_folder import point_reports, read_sweep, run_duration_s, run_harmonics

GRID_F = (5.0, 10.0, 20.0, 30.0, 40.0, 50.0)
GRID_C = (20.0, 60.0, 100.0)


@pytest.fixture(scope="module")
def params():
    return load_params(overrides={"output_conversion_time": 0.0})


@pytest.fixture(scope="module")
def practice_none(practice_dir):
    return read_sweep(practice_dir("practice_none"))


@pytest.fixture(scope="module")
def practice_junction(practice_dir):
    return read_sweep(practice_dir("practice_junction"))


def _raw_variants(folder):
    """(BOM, CRLF, decimal comma, unit) of each file, read from the bytes."""
    out = set()
    for p in sorted(folder.glob("*.txt")):
        b = p.read_bytes()
        unit = next(ln for ln in b.splitlines() if ln.lstrip(b"\xef\xbb\xbf").startswith(b"Unit;"))
        data = b[b.index(b"[Data]") :]
        out.add((b.startswith(b"\xef\xbb\xbf"), b"\r\n" in b, b"," in data, unit.strip()))
    return out


def test_archives_hold_the_files_as_made(practice_dir):
    """The copies are byte-identical: both folders keep their own encoding, line ending and decimal."""
    none, junction = practice_dir("practice_none"), practice_dir("practice_junction")
    assert len(list(none.glob("*.txt"))) == 36 and len(list(junction.glob("*.txt"))) == 36
    assert _raw_variants(none) == {(False, False, False, b"Unit;g")}
    assert _raw_variants(junction) == {(True, True, True, "Unit;m/s²".encode())}
    # sha256 of the originals in ../shared/data, taken when they were copied
    for path, digest in [
        (none / "0001_f5_c20_single.txt", "e7043a8e1d881bcd656cebfcc5b91abdf83dde52f6c533d7ef3cb3c5ca11d4ae"),
        (junction / "0036_f50_c100_dual.txt", "637b11c2dc875f7e4c5df62bed5ae9c035ec3c8bd9fbf4eb787aa7fe9c780352"),
        (none / "sweep.csv", "1e5d6371652aba11c693ff331eac7d8d3282af172a881aab2440cbfc87ac59b9"),
    ]:
        assert hashlib.sha256(path.read_bytes()).hexdigest() == digest, path.name


@pytest.mark.parametrize("name", ["practice_none", "practice_junction"])
def test_practice_sweeps_import_completely(name, request):
    sweep = request.getfixturevalue(name)
    assert len(sweep.runs) == 36 and sweep.unlisted == ()
    assert {(r.frequency_hz, r.command_pct) for r in sweep.runs} == {(f, c) for f in GRID_F for c in GRID_C}
    for r in sweep.runs:
        rec = r.record
        assert rec.sample_rate_hz == 25600.0 and rec.quantity == "acceleration"
        assert rec.values.size == int(rec.metadata["Samples"])
        assert rec.trigger_delay_s == 0.0
        assert f"f={r.frequency_hz:g} Hz" in rec.metadata["Comment"] and r.valves in rec.metadata["Comment"]
        # the record covers the whole run from the trigger (round(N/(f Ts)) PLC samples)
        duration = run_duration_s(r.frequency_hz, r.periods)
        assert rec.t[0] == 0.0 and abs(rec.t[-1] - duration) < 1 / rec.sample_rate_hz
    reports = point_reports(sweep, load_params(overrides={"output_conversion_time": 0.0}).plc_period)
    assert len(reports) == 18 and all(p.complete for p in reports)
    assert all(np.isfinite(list(p.metrics.summary().values())).all() for p in reports)


def test_same_signal_in_g_and_in_m_per_s2(practice_none, practice_junction):
    """Units: practice_none is in g, practice_junction in m/s²; both are SI after parsing."""
    a = practice_none.runs[0].record.values
    b = practice_junction.runs[0].record.values
    # same rig and point, slightly different physics: same order of magnitude, not scaled by 9.81
    ratio = np.std(a) / np.std(b)
    assert 0.8 < ratio < 1.25


def test_practice_none_matches_baseline_first_harmonic(practice_none, params):
    runs = practice_none.runs
    sims = simulate_batch([run_spec(params, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in runs])
    assert len(sims) == 36
    worst_amp = worst_phase = 0.0
    for r, sim in zip(runs, sims):
        meas = run_harmonics(r, params.plc_period)
        d_amp = meas.amplitude(1) / sim.amplitude(1) - 1
        d_phase = (meas.phase_deg(1) - sim.phase_deg(1) + 180.0) % 360.0 - 180.0
        assert abs(d_amp) < 0.0015, f"{r.file}: amplitude {d_amp:+.4%} off the baseline"
        assert abs(d_phase) < 0.05, f"{r.file}: phase {d_phase:+.4f}° off the baseline"
        worst_amp, worst_phase = max(worst_amp, abs(d_amp)), max(worst_phase, abs(d_phase))
    # the check can fail: a record read 1 % too large, or delayed by 0.05 ms at 50 Hz, would not pass
    assert worst_amp > 0 and worst_phase > 0


def test_practice_junction_differs_from_baseline(practice_junction, params):
    """The junction-loss sweep is measurably not the baseline (the comparison has teeth)."""
    runs = [r for r in practice_junction.runs if r.valves == "dual" and r.command_pct == 100.0]
    sims = simulate_batch([run_spec(params, r.frequency_hz, r.command_pct, r.valves, r.periods) for r in runs])
    worst = max(abs(run_harmonics(r).amplitude(1) / s.amplitude(1) - 1) for r, s in zip(runs, sims))
    assert worst > 0.005
