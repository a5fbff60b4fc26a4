"""The independent sweep generator (tests/independent): golden agreement, every chain effect present
in the written record, the project's parser reads its files, the noise level is as asked.

The generator shares no code with rig/ (tests/independent's docstring); these tests use rig only
to read its files (rig.vibxpert / rig.diagnose.load), and fit harmonics with the generator's own
fit (tests/independent/harmonics.py). Tolerances: spec golden README allows 0.2 % / 0.2°; the
generator is held to 0.05 % / 0.02° on its own grid and 0.05 % / 0.03° through the files
(measured: 5e-6 / 4e-4° and 1.2e-4 / 0.011°).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from rig.diagnose.load import load_sweep
from tests.independent import CAUSES, grid, make_sweep, resolve, simulate
from tests.independent import harmonics as H
from tests.independent.chain import valve_voltages
from tests.independent.physics import Physics, run_samples, table_counts

GOLDEN = {(float(r["frequency_hz"]), float(r["command_pct"])): r
          for r in csv.DictReader(open(Path(__file__).parents[1] / "data" / "golden" / "baseline_grid.csv"))}
AMP_TOL = 5e-4
PHASE_TOL_DEG = 0.02
FILE_PHASE_TOL_DEG = 0.03
GAIN_TOL = 0.002
QUIET = (0.0, 0.0)


def _wrap(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0


def _duration(f: float, periods: int = 8) -> float:
    return run_samples(f, periods) * 1e-3


def _record_h(run, periods: int = 8) -> np.ndarray:
    rec = run.record
    return H.fit(rec.t, rec.values, run.frequency_hz, _duration(run.frequency_hz, periods), periods, rec.quantity,
                 rec.sample_rate_hz)


@pytest.fixture(scope="module")
def golden_sim():
    pts = [(f, c, m) for f in (5.0, 20.0, 50.0) for c in (20.0, 100.0) for m in ("single", "dual", "ideal")]
    return pts, simulate(pts, Physics())


def test_integrator_reproduces_golden_harmonics(golden_sim):
    pts, s = golden_sim
    for i, (f, c, m) in enumerate(pts):
        h = H.fit(s.traj.t[:, i], s.traj.x[:, i], f, s.durations[i], 8)
        g = GOLDEN[(f, c)]
        assert abs(abs(h[0]) * 1e3 / float(g[f"{m}_h1_amp_mm"]) - 1) < AMP_TOL, (f, c, m)
        assert abs(_wrap(math.degrees(np.angle(h[0])) - float(g[f"{m}_h1_phase_deg"]))) < PHASE_TOL_DEG, (f, c, m)
        for k in (2, 3):
            # 0.2 % of h_k, with a floor of 1e-5 of h1: the smallest golden h3 (31 nm at 50 Hz / 20 %)
            # comes out 0.34 nm (4e-6 of h1) off at 5 substeps
            assert abs(abs(h[k - 1]) * 1e3 - float(g[f"{m}_h{k}_amp_mm"])) < 0.002 * float(g[f"{m}_h{k}_amp_mm"]) + 1e-5 * abs(h[0]) * 1e3


def test_integrator_reproduces_golden_metrics(golden_sim):
    pts, s = golden_sim
    hs = {p: H.fit(s.traj.t[:, i], s.traj.x[:, i], p[0], s.durations[i], 8) for i, p in enumerate(pts)}
    for f in (5.0, 20.0, 50.0):
        for c in (20.0, 100.0):
            got = H.metrics(hs[(f, c, "single")], hs[(f, c, "dual")])
            g = GOLDEN[(f, c)]
            for key in ("improvement", "peak_bias_gain", "bias_gain_max", "bias_gain_min", "gain_d_max", "gain_d_min"):
                assert abs(got[key] - float(g[key])) < GAIN_TOL, (f, c, key)
            assert abs(got["amp_dual_mm"] / float(g["amp_dual_mm"]) - 1) < AMP_TOL


@pytest.mark.parametrize("quantity", ["acceleration", "velocity", "displacement"])
def test_written_records_read_by_the_project_parser_agree_with_golden(tmp_path, quantity):
    pts = grid(frequencies=(20, 50), commands=(20, 100))
    truth = make_sweep(tmp_path / "s", causes=[], quantity=quantity, grid=pts, noise=QUIET, seed=1)
    runs = load_sweep(tmp_path / "s")
    assert [(r.frequency_hz, r.command_pct, r.valves, r.periods) for r in runs] == [(f, c, m, 8) for f, c, m in pts]
    assert all(r.record.quantity == quantity for r in runs)
    assert truth["effects"] == {} and truth["quantity"] == quantity
    for r in runs:
        h = _record_h(r)
        g = GOLDEN[(r.frequency_hz, r.command_pct)]
        assert abs(abs(h[0]) * 1e3 / float(g[f"{r.valves}_h1_amp_mm"]) - 1) < AMP_TOL, (quantity, r.file)
        assert abs(_wrap(math.degrees(np.angle(h[0])) - float(g[f"{r.valves}_h1_phase_deg"]))) < FILE_PHASE_TOL_DEG


@pytest.mark.parametrize("layout", [
    {"decimal": ".", "newline": "\n"},
    {"encoding": "cp1252", "unit": "m/s^2"},
    {"encoding": "utf-8-sig", "time_column": False, "unit": "g"},
])
def test_file_layouts_read_back_the_same_values(tmp_path, layout):
    pts = [(50.0, 100.0, "dual")]
    make_sweep(tmp_path / "a", grid=pts, noise=QUIET, seed=2)
    make_sweep(tmp_path / "b", grid=pts, noise=QUIET, seed=2, chain=layout)
    a, b = load_sweep(tmp_path / "a")[0].record, load_sweep(tmp_path / "b")[0].record
    assert b.sample_rate_hz == a.sample_rate_hz == 12800.0
    np.testing.assert_allclose(b.values, a.values, rtol=1e-7, atol=1e-9 * np.max(np.abs(a.values)))


def _one(tmp_path, name, chain=None, quantity="acceleration", pts=((20.0, 100.0, "single"),), noise=QUIET, causes=(), seed=5):
    truth = make_sweep(tmp_path / name, grid=list(pts), chain=chain, quantity=quantity, noise=noise, causes=causes, seed=seed)
    return load_sweep(tmp_path / name), truth


def test_hum_is_a_line_at_50_hz(tmp_path):
    clean, _ = _one(tmp_path, "clean")
    hummed, truth = _one(tmp_path, "hum", chain={"hum": {"amplitude": 0.5, "harmonics": (1.0, 0.0, 0.3)}})
    x, x0 = hummed[0].record.values, clean[0].record.values
    n = x.size  # 8 periods of 20 Hz = 0.4 s: 2.5 Hz bins, 50 and 150 Hz on bins
    freqs = np.fft.rfftfreq(n, 1 / hummed[0].record.sample_rate_hz)
    i50, i150 = int(np.argmin(np.abs(freqs - 50))), int(np.argmin(np.abs(freqs - 150)))
    line = np.abs(np.fft.rfft(x - x0)) * 2 / n
    assert line[i50] == pytest.approx(0.5, rel=1e-3)
    assert line[i150] == pytest.approx(0.15, rel=1e-3)
    spec, spec0 = np.abs(np.fft.rfft(x)) * 2 / n, np.abs(np.fft.rfft(x0)) * 2 / n
    assert spec[i50] > 5 * spec0[i50]  # visible in the record's own spectrum
    assert truth["runs"][0]["hum_amplitude"] == 0.5


def test_creep_is_a_trend_in_displacement(tmp_path):
    clean, _ = _one(tmp_path, "clean", quantity="displacement")
    crept, _ = _one(tmp_path, "creep", quantity="displacement", chain={"creep": {"rate": 2e-4, "settle": 5e-5, "tau": 0.02}})
    d = crept[0].record.values - clean[0].record.values
    t = crept[0].record.t
    expected = 2e-4 * t + 5e-5 * (1 - np.exp(-t / 0.02))
    np.testing.assert_allclose(d, expected, atol=1e-9)
    late = t > 0.3  # settled: a straight line of slope `rate`
    assert np.polyfit(t[late], d[late], 1)[0] == pytest.approx(2e-4, rel=1e-3)
    assert np.mean(d[late]) > 50 * np.std(clean[0].record.values) * 1e-3  # not lost in the signal's scale


def test_creep_in_acceleration_is_the_second_derivative(tmp_path):
    clean, _ = _one(tmp_path, "clean")
    crept, _ = _one(tmp_path, "creep", chain={"creep": {"rate": 2e-4, "settle": 5e-5, "tau": 0.05}})
    t = crept[0].record.t
    np.testing.assert_allclose(crept[0].record.values - clean[0].record.values, -5e-5 / 0.05**2 * np.exp(-t / 0.05), atol=1e-6)


def test_dac_converts_channels_in_turn():
    table = table_counts(50.0, 100.0)
    n = run_samples(50.0, 8)
    t = np.arange(0, 0.1, 1e-5) + 3e-6
    dac = {"conversion_time": 8e-4, "channels": 2}
    u1, u2 = valve_voltages(t, table, n, "dual", 1e-3, dac, phase=2e-4)
    e1 = t[1:][np.diff(u1) != 0]
    e2 = t[1:][np.diff(u2) != 0]
    assert e1.size > 40 and e2.size > 40
    # valve 1 changes only at phi + j 1.6 ms, valve 2 only t_c = 0.8 ms later in the module's cycle
    def phase_in_cycle(e, origin):
        return np.mod(e - origin + 1e-5, 1.6e-3) - 1e-5
    np.testing.assert_allclose(phase_in_cycle(e1, 2e-4), 0.0, atol=1.1e-5)
    np.testing.assert_allclose(phase_in_cycle(e2, 2e-4 + 8e-4), 0.0, atol=1.1e-5)
    assert abs(e1[0] - 1.8e-3) < 2e-5  # the conversion at 0.2 ms took sample 0 (0 V); the next one sample 1
    # each conversion holds the sample the PLC wrote last
    i = np.searchsorted(t, 0.0503)
    assert u1[i] == pytest.approx(table[49 % table.size] * 10 / 27648)  # converted at 0.0498 = 2e-4 + 31 * 1.6e-3
    ideal1, _ = valve_voltages(t, table, n, "dual", 1e-3, None)
    assert np.count_nonzero(np.diff(ideal1)) > 1.5 * e1.size  # the ideal hold changes every 1 ms


def test_dac_lags_the_record_by_about_half_its_cycle(tmp_path):
    # docs/model.md: the fitted module (0.8 ms, 2 channels) gives about 0.8 ms more delay than the
    # ideal hold (14.6 deg at 50 Hz); the phase is drawn per run, so allow the spread of phases
    ideal, _ = _one(tmp_path, "ideal", pts=[(50.0, 100.0, "single")])
    lag, truth = _one(tmp_path, "dac", pts=[(50.0, 100.0, "single")], chain={"dac": {"conversion_time": 8e-4, "channels": 2}})
    d = _wrap(math.degrees(np.angle(_record_h(lag[0])[0] / _record_h(ideal[0])[0])))
    assert -18.0 < d < -11.0
    assert 0 <= truth["runs"][0]["dac_phase_s"] < 1.6e-3


def test_clock_offset_stretches_the_time_axis(tmp_path):
    pts = [(50.0, 100.0, "single")]
    ok, _ = _one(tmp_path, "ok", pts=pts)
    off, _ = _one(tmp_path, "off", pts=pts, chain={"clock_ppm": 500.0})
    h0, h1 = _record_h(ok[0])[0], _record_h(off[0])[0]
    # sample n is taken at n / (fs (1 + 5e-4)) while the file says n / fs: at the window's centre
    # (0.12 s) a 50 Hz line appears 360 * 50 * 0.12 * 5e-4 = 1.08 deg early... i.e. lagging in file time
    t_mid = 0.5 * (0.08 + 0.16)
    assert _wrap(math.degrees(np.angle(h1 / h0))) == pytest.approx(-360 * 50 * t_mid * 5e-4, rel=0.05)
    assert abs(h1) / abs(h0) == pytest.approx(1.0, abs=5e-3)


def test_mount_resonance_is_a_second_order_filter(tmp_path):
    pts = [(50.0, 100.0, "single")]
    ok, _ = _one(tmp_path, "ok", pts=pts)
    res, _ = _one(tmp_path, "res", pts=pts, chain={"resonance": {"frequency": 1500.0, "damping": 0.05}})
    r = 50.0 / 1500.0
    H1 = 1.0 / (1 - r * r + 2j * 0.05 * r)
    ratio = _record_h(res[0])[0] / _record_h(ok[0])[0]
    assert abs(ratio) == pytest.approx(abs(H1), abs=1e-4)
    assert math.degrees(np.angle(ratio)) == pytest.approx(math.degrees(np.angle(H1)), abs=0.01)
    # and it rings at its own frequency: more content near 1.5 kHz than without it
    def band(x):
        s = np.abs(np.fft.rfft(x))
        f = np.fft.rfftfreq(x.size, 1 / 12800.0)
        return s[(f > 1300) & (f < 1700)].sum()
    assert band(res[0].record.values) > 1.5 * band(ok[0].record.values)


@pytest.mark.parametrize("noise,expect", [((0.0, 0.02), lambda clean: 0.02), ((0.01, 0.0), lambda clean: 0.01 * np.std(clean))])
def test_noise_level_is_as_asked(tmp_path, noise, expect):
    pts = [(50.0, 60.0, "dual")]
    clean, _ = _one(tmp_path, "clean", pts=pts)
    noisy, truth = _one(tmp_path, "noisy", pts=pts, noise=noise)
    c = clean[0].record.values
    d = noisy[0].record.values - c
    assert np.std(d) == pytest.approx(expect(c), rel=0.04)  # 2048 samples: 1.6 % standard error
    assert abs(np.mean(d)) < 4 * expect(c) / math.sqrt(d.size)
    assert truth["runs"][0]["noise_sigma"] == pytest.approx(expect(c), rel=1e-6)


def test_measurement_delay_and_sensor_gain_act_on_the_record_only(tmp_path):
    pts = [(50.0, 100.0, "single")]
    ok, _ = _one(tmp_path, "ok", pts=pts)
    late, truth = _one(tmp_path, "late", pts=pts, causes={"measurement_delay": 1e-3, "sensor_gain": 1.05})
    ratio = _record_h(late[0])[0] / _record_h(ok[0])[0]
    assert truth["effects"] == {"measurement_delay": 1e-3, "sensor_gain": 1.05}
    assert abs(ratio) == pytest.approx(1.05, rel=2e-4)
    assert math.degrees(np.angle(ratio)) == pytest.approx(-360 * 50 * 1e-3, abs=0.02)


def test_every_cause_changes_the_record_and_is_named_by_its_fields(tmp_path):
    pts = [(50.0, 100.0, "single"), (50.0, 100.0, "dual")]
    base, _ = _one(tmp_path, "base", pts=pts)
    h_base = [_record_h(r)[0] for r in base]
    for name in CAUSES:
        runs, truth = _one(tmp_path, name, pts=pts, causes=[name], seed=3)
        assert set(truth["effects"]) == {fld for fld, _, _ in CAUSES[name]}
        h = [_record_h(r)[0] for r in runs]
        change = [abs(a / b - 1) for a, b in zip(h, h_base)]
        assert max(change) > 3e-3, (name, change)  # above the 0.5 % noise level's reach per run
        if name in ("valve_mismatch", "valve2_lag"):
            assert change[0] < 1e-9, name  # valve 2 only: the single run is unchanged


def test_seeded_magnitudes_are_reproducible_and_given_values_kept():
    a = resolve(["friction", "junction_loss"], 4)
    assert a == resolve(["friction", "junction_loss"], 4)
    assert a != resolve(["friction", "junction_loss"], 5)
    b = resolve({"friction": 150.0, "external_load": {"load_mass": 12.0}}, 4)
    assert b["coulomb_friction"] == 150.0 and b["load_mass"] == 12.0 and 1e6 <= b["load_stiffness"] <= 4e6
    with pytest.raises(ValueError, match="unknown cause"):
        resolve(["sensor_drift"], 1)


def test_end_stop_is_an_error_not_a_record(tmp_path):
    with pytest.raises(ValueError, match="end stop"):
        make_sweep(tmp_path / "s", grid=[(5.0, 100.0, "single")], causes={"leakage": 1e-9}, noise=QUIET)


def test_generator_covers_the_projects_catalogue():
    # the project's names (read, not imported into the generator): a cause added to rig/diagnose
    # without a counterpart here fails this test
    from rig.diagnose.causes import catalogue
    from rig.model.params import RigParams

    project = {c.name: set(c.fields) for c in catalogue(RigParams())}
    ours = {name: {fld for fld, _, _ in entries} for name, entries in CAUSES.items()}
    assert ours == project


def test_cases_cover_every_cause_on_every_quantity():
    from tests.independent.cases import QUANTITIES, all_cases

    full = all_cases("full")
    singles = {(c.causes[0], c.quantity) for c in full if c.kind == "single"}
    assert singles == {(name, q) for name in CAUSES for q in QUANTITIES}
    assert {c.kind for c in full} == {"single", "pair", "triple", "chain"}
    small = all_cases("small")
    assert {c.causes[0] for c in small if c.kind == "single"} == set(CAUSES)
    assert len({c.name for c in full}) == len(full)


def test_supply_relief_ideal_by_default_and_spec_law_on_request():
    # docs/model.md: with the ideal relief a pump above the peak demand (Q_p = 5e-4 m³/s) is the
    # baseline; the spec's law q_r = 1e-8 (p_S - p_s)+ lifts the supply instead (+1.7 % at 2e-3)
    pts = [(50.0, 100.0, "dual")]

    def h1(p):
        s = simulate(pts, p)
        return abs(H.fit(s.traj.t[:, 0], s.traj.x[:, 0], 50.0, s.durations[0], 8)[0])

    base = h1(Physics())
    assert h1(Physics(Qp=5e-4)) == pytest.approx(base, rel=1e-9)
    assert h1(Physics(Qp=3e-4)) < 0.99 * base  # a weak pump droops
    assert h1(Physics(Qp=2e-3, relief="spec")) / base - 1 == pytest.approx(0.017, abs=0.004)
