"""§5 metrics: displacement, velocity and acceleration of one run give one periodic displacement."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from rig.errors import MetricsError
from rig.model import analysis_window, command_table, fit_harmonics, load_params, point_metrics, simulate_table


@pytest.fixture(scope="module")
def run20():
    p = load_params()
    tab = command_table(20, 100)
    return tab, simulate_table(p, tab, "dual")


def test_the_three_quantities_agree(run20):
    tab, tr = run20
    window = analysis_window(20, tab.run_samples() * 1e-3, 8)
    hx = fit_harmonics(tr.t, tr.x, 20, window)
    hv = fit_harmonics(tr.t, tr.v, 20, window, quantity="velocity")
    # A measured accelerometer signal, sampled at the VIBXPERT's 25.6 kHz.
    t = np.arange(int(tr.t[-1] * 25600) + 1) / 25600
    a = CubicSpline(tr.t, tr.v).derivative()(t)
    ha = fit_harmonics(t, a, 20, window, quantity="acceleration", sample_rate_hz=25600)
    for h in (hv, ha):
        assert h.amplitude(1) == pytest.approx(hx.amplitude(1), rel=1e-4)
        assert abs(h.phase_deg(1) - hx.phase_deg(1)) < 0.02
        assert h.amplitude(2) == pytest.approx(hx.amplitude(2), rel=2e-3)


def test_trend_is_absorbed_and_harmonics_above_nyquist_left_out():
    f = 20.0
    t = np.arange(0, 0.4, 1 / 1000)
    x = 1e-3 * np.cos(2 * np.pi * f * t + 0.3) + 0.02 * t + 5e-4  # drift and offset
    h = fit_harmonics(t, x, f, analysis_window(f, 0.4, 8))
    assert h.amplitude(1) == pytest.approx(1e-3, rel=1e-9)
    assert h.phase_deg(1) == pytest.approx(np.degrees(0.3), abs=1e-6)
    assert len(h.coeffs) == 10
    h_slow = fit_harmonics(t[::4], x[::4], f, analysis_window(f, 0.4, 8))  # 250 Hz sampling
    assert len(h_slow.coeffs) == 6  # 6 x 20 Hz < 125 Hz Nyquist < 7 x 20 Hz


def test_gains_follow_the_paper_definitions(run20):
    p = load_params()
    tab = command_table(20, 100)
    hs = fit_harmonics(*_xy(simulate_table(p, tab, "single")), 20, analysis_window(20, 0.4, 8))
    _, tr = run20
    hd = fit_harmonics(tr.t, tr.x, 20, analysis_window(20, 0.4, 8))
    m = point_metrics(hs, hd)
    assert np.max(np.abs(m.gain_s)) == pytest.approx(1.0)
    np.testing.assert_allclose(m.gain_e, m.gain_s - m.gain_d)
    np.testing.assert_allclose(m.gain_e, (2 * m.x_single - m.x_dual) / np.max(np.abs(m.x_single)))
    assert m.peak_bias_gain == pytest.approx(np.max(np.abs(m.gain_e)))
    assert m.improvement == pytest.approx(m.amp_dual_mm / m.amp_single_mm - 1)


def _xy(tr):
    return tr.t, tr.x


def test_bad_inputs_are_named():
    t = np.arange(100) / 1000
    with pytest.raises(MetricsError, match="quantity 'jerk'"):
        fit_harmonics(t, t, 20, (0, 0.1), quantity="jerk")
    with pytest.raises(MetricsError, match="NaN"):
        fit_harmonics(t, np.full(100, np.nan), 20, (0, 0.1))
    with pytest.raises(MetricsError, match="too few"):
        fit_harmonics(t[:10], t[:10], 20, (0, 0.01))
    with pytest.raises(MetricsError, match="nothing after the 4 settling periods"):
        analysis_window(20, 0.4, 4)
    with pytest.raises(MetricsError, match="need"):
        analysis_window(20, 0.2, 8)


def _lstsq_fit(t, y, f, window, k_max, trend):
    """The fit written out independently: numpy's SVD least squares on an explicit design."""
    sel = (t >= window[0] - 1e-9) & (t < window[1] - 1e-9)
    ts = t[sel]
    ph = 2 * np.pi * f * np.outer(ts, np.arange(1, k_max + 1))
    cols = [np.ones_like(ts)] + ([ts - ts.mean()] if trend else [])
    coef = np.linalg.lstsq(np.column_stack(cols + [np.cos(ph), np.sin(ph)]), y[sel], rcond=None)[0]
    off = len(cols)
    return coef[off : off + k_max] - 1j * coef[off + k_max :]


def test_fits_on_one_grid_share_a_solver_and_match_an_svd_fit(monkeypatch):
    from rig.model import metrics

    monkeypatch.setattr(metrics, "_solvers", type(metrics._solvers)())
    monkeypatch.setattr(metrics, "_solver_bytes", 0)
    rng = np.random.default_rng(3)
    f, t = 20.0, np.arange(0, 0.4, 1 / 1000)
    window = analysis_window(f, 0.4, 8)
    for quantity, trend in (("displacement", True), ("velocity", False)):
        for _ in range(3):
            y = rng.normal(size=t.size) + 0.01 * t
            h = fit_harmonics(t, y, f, window, quantity=quantity)
            want = _lstsq_fit(t, y, f, window, 10, trend)
            if quantity == "velocity":
                want = want / (1j * np.arange(1, 11) * 2 * np.pi * f)
            np.testing.assert_allclose(h.coeffs, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    assert len(metrics._solvers) == 2  # one per quantity's design, not one per fit
    # A grid of the same size and frequency but 1 ns later is another grid: its own solver, its own fit.
    t2 = t + 1e-9
    y = rng.normal(size=t.size)
    h = fit_harmonics(t2, y, f, window)
    np.testing.assert_allclose(h.coeffs, _lstsq_fit(t2, y, f, window, 10, True), rtol=1e-9, atol=1e-12)
    assert len(metrics._solvers) == 3


def test_the_solver_cache_keeps_to_its_byte_budget(monkeypatch):
    from rig.model import metrics

    monkeypatch.setattr(metrics, "_solvers", type(metrics._solvers)())
    monkeypatch.setattr(metrics, "_solver_bytes", 0)
    t = np.arange(0, 0.4, 1 / 1000)
    one = 22 * 200 * 8  # the displacement design of a 20 Hz window: 22 columns, 200 samples
    monkeypatch.setattr(metrics, "SOLVER_CACHE_BYTES", 2 * one)
    for f in (20.0, 20.0 + 1e-6, 20.0 + 2e-6, 20.0 + 3e-6):
        h = fit_harmonics(t, np.cos(2 * np.pi * f * t), f, analysis_window(f, 0.4, 8))
        assert h.amplitude(1) == pytest.approx(1.0, rel=1e-9)
        assert metrics._solver_bytes == sum(m.nbytes for _, m in metrics._solvers.values()) <= 2 * one
    assert len(metrics._solvers) == 2
    monkeypatch.setattr(metrics, "SOLVER_CACHE_BYTES", 0)  # off: nothing kept
    metrics._solvers.clear()
    metrics._solver_bytes = 0
    fit_harmonics(t, np.cos(2 * np.pi * 20 * t), 20.0, analysis_window(20.0, 0.4, 8))
    assert len(metrics._solvers) == 0
