"""The noise estimate (rig/diagnose/noise.py) on synthetic records of known noise (issue 27, class 1).

Each record is a periodic displacement (or its velocity) with white noise of
known standard deviation, plus one slow or line effect the estimate must not
count: creep (a linear drift of the mean), a mean that settles after the
start, a quadratic wander, mains hum at 50 Hz (next to harmonic 1 at 40 Hz,
between harmonics at 35 Hz), and in a velocity record a drifting offset. The
truth is the standard error of Re H1 of a least-squares fit in white noise:
sigma sqrt(2/n) relative to |H1|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from rig.diagnose.noise import record_noise
from rig.model.metrics import analysis_window, fit_harmonics

FS = 2560.0
PERIODS = 8
AMP = 5e-3  # 5 mm


@dataclass
class Rec:
    t: np.ndarray
    values: np.ndarray
    quantity: str
    sample_rate_hz: float = FS


def _record(f: float, sigma_rel: float, seed: int, extra=None, quantity: str = "displacement"):
    """(record, harmonics, true relative standard error of Re H1)."""
    rng = np.random.default_rng(seed)
    dur = PERIODS / f
    t = np.arange(int(round(dur * FS))) / FS
    w = 2 * math.pi * f
    x = AMP * (np.sin(w * t) + 0.05 * np.sin(2 * w * t + 0.3) + 0.02 * np.cos(3 * w * t))
    if quantity == "velocity":
        y = AMP * w * (np.cos(w * t) + 0.1 * np.cos(2 * w * t + 0.3) - 0.06 * np.sin(3 * w * t))
        scale = AMP * w
    else:
        y = x
        scale = AMP
    sigma = sigma_rel * scale
    y = y + rng.normal(0.0, sigma, t.size)
    if extra is not None:
        y = y + extra(t, scale)
    rec = Rec(t, y, quantity)
    win = analysis_window(f, dur, PERIODS)
    h = fit_harmonics(t, y, f, win, quantity=quantity, sample_rate_hz=FS)
    n = int(np.sum((t >= win[0]) & (t < win[1])))
    return rec, h, dur, sigma * math.sqrt(2.0 / n) / scale


EFFECTS = {
    "none": None,
    "creep": lambda t, s: 0.8 * s * t,  # mean creeps 0.8 amplitudes per second
    "settling": lambda t, s: 0.5 * s * np.exp(-t / 0.15),  # the mean settles after the start
    "quadratic": lambda t, s: 0.3 * s * (t / t[-1]) ** 2,
    "hum": lambda t, s: 0.02 * s * np.sin(2 * math.pi * 50.0 * t + 0.4) + 0.01 * s * np.sin(2 * math.pi * 100.0 * t),
    "creep_and_hum": lambda t, s: 0.5 * s * t + 0.02 * s * np.sin(2 * math.pi * 50.0 * t),
}


def _ratio(f, effect, quantity="displacement", seeds=range(6), sigma_rel=5e-4):
    r = []
    for seed in seeds:
        rec, h, dur, truth = _record(f, sigma_rel, seed, EFFECTS[effect], quantity)
        est = record_noise(rec, h, f, dur, PERIODS)
        assert est is not None
        r.append(est[0] / truth)
    return np.array(r)


@pytest.mark.parametrize("effect", sorted(EFFECTS))
@pytest.mark.parametrize("f", [10.0, 22.0, 40.0])
def test_noise_is_not_inflated_by_slow_motion_or_hum(f, effect):
    r = _ratio(f, effect)
    # Each estimate within a factor 3 of the truth (a few bins: a chi-square of ~8 degrees of freedom), their mean within 30 %.
    assert np.all((r > 0.33) & (r < 3.0)), r
    assert 0.7 < float(np.exp(np.mean(np.log(r)))) < 1.3, r


@pytest.mark.parametrize("effect", ["none", "creep", "settling"])
def test_velocity_record_with_drifting_offset(effect):
    def offset(t, s):
        base = EFFECTS[effect](t, s) if EFFECTS[effect] else 0.0
        return base + 0.05 * s + 0.1 * s * t  # an offset that drifts
    EFFECTS["_v"] = offset
    try:
        r = _ratio(20.0, "_v", quantity="velocity")
    finally:
        del EFFECTS["_v"]
    assert 0.7 < float(np.exp(np.mean(np.log(r)))) < 1.3, r


def test_noise_still_follows_the_noise():
    """Ten times the noise reads ten times the estimate (the estimate is not a constant)."""
    lo = _ratio(22.0, "creep", sigma_rel=5e-4)
    hi = _ratio(22.0, "creep", sigma_rel=5e-3)
    assert np.allclose(np.exp(np.mean(np.log(hi))), np.exp(np.mean(np.log(lo))), rtol=0.35)


def test_a_single_unknown_line_next_to_h1_is_dropped():
    """A disturbance at one frequency next to harmonic 1 (not a mains line) is not counted as noise."""
    f = 20.0
    EFFECTS["_l"] = lambda t, s: 0.01 * s * np.sin(2 * math.pi * (f * 1.5) * t)
    try:
        r = _ratio(f, "_l")
    finally:
        del EFFECTS["_l"]
    assert float(np.exp(np.mean(np.log(r)))) < 1.5, r


def test_without_the_trend_creep_and_settling_inflate_the_noise(monkeypatch):
    """The test can fail: with a constant only (the old estimate), creep reads as far more noise."""
    import rig.diagnose.noise as noise

    monkeypatch.setattr(noise, "TREND_DEGREE", 0)
    assert float(np.median(_ratio(22.0, "creep"))) > 5.0
    assert float(np.median(_ratio(22.0, "settling"))) > 5.0


def test_hum_on_the_fundamental_is_measured_on_the_other_runs():
    """At 50 Hz the mains hum sits on harmonic 1 and cannot be fitted apart; its size, measured in
    the runs at 20 and 35 Hz (where it is a line of its own), becomes noise of the 50 Hz run."""
    from rig.diagnose.noise import with_hum
    from rig.diagnose.residuals import MeasuredRun
    from rig.diagnose.noise import record_noise_and_hum

    hum_rel = 0.004  # 0.4 % of AMP, in displacement
    EFFECTS["_h"] = lambda t, s: hum_rel * AMP * np.sin(2 * math.pi * 50.0 * t + 1.0)
    try:
        runs = []
        for f in (20.0, 35.0, 50.0):
            rec, h, dur, truth = _record(f, 5e-4, 3, EFFECTS["_h"])
            noise, hum = record_noise_and_hum(rec, h, f, dur, PERIODS)
            runs.append(MeasuredRun(f, 50.0, "single", PERIODS, h, noise=noise, hum=hum))
    finally:
        del EFFECTS["_h"]
    assert 0.8 * hum_rel * AMP < runs[0].hum["lines"][50.0] < 1.2 * hum_rel * AMP
    assert 50.0 not in runs[2].hum["lines"]
    out = with_hum(runs)
    rel_h1 = hum_rel * AMP / abs(runs[2].harmonics.coeffs[0])
    assert out[2].noise[0] == pytest.approx(math.hypot(runs[2].noise[0], rel_h1 / math.sqrt(2)), rel=0.2)
    assert out[2].noise[0] > 5 * runs[2].noise[0]
    assert any("50 Hz mains line" in n for n in out[2].notes)
    assert np.array_equal(out[0].noise, runs[0].noise) and not out[0].notes


def _staircase_record(f: float, sigma_rel: float, seed: int, periods: int = 6, fs: float = 12800.0):
    """An acceleration record of a 1 kHz staircase (the PLC's outputs, periodic with the run: its
    steps are harmonics far above the fit's 10) with white noise; a 2-period analysis window."""
    rng = np.random.default_rng(seed)
    dur = periods / f
    t = np.arange(int(round(dur * fs))) / fs
    held = np.floor(t * 1000.0) / 1000.0  # the 1 kHz sample-and-hold
    w = 2 * math.pi * f
    scale = AMP * w * w
    y = scale * (np.sin(w * held) + 0.05 * np.sin(2 * w * held + 0.3))
    y = y + rng.normal(0.0, sigma_rel * scale, t.size)
    rec = Rec(t, y, "acceleration", fs)
    win = analysis_window(f, dur, periods)
    h = fit_harmonics(t, y, f, win, quantity="acceleration", sample_rate_hz=fs)
    n = int(np.sum((t >= win[0]) & (t < win[1])))
    return rec, h, dur, sigma_rel * math.sqrt(2.0 / n)


def _staircase_ratios(seeds=range(5)):
    out = []
    for seed in seeds:
        rec, h, dur, truth = _staircase_record(20.0, 5e-4, seed)
        est = record_noise(rec, h, 20.0, dur, 6)
        assert est is not None
        out.append(est[0] / truth)
    return np.array(out)


def test_high_harmonics_of_a_short_acceleration_record_are_not_noise():
    """The trend's columns must not carry the staircase's high harmonics into the bins next to
    harmonic 1 (CI, 2026-12-24: a 2-period window read 6 % of noise where there was 0.03 %)."""
    r = _staircase_ratios()
    assert 0.4 < float(np.exp(np.mean(np.log(r)))) < 2.5, r


def test_without_removing_the_high_harmonics_the_staircase_reads_as_noise(monkeypatch):
    """The test above can fail: with the high harmonics left in, the estimate is many times the truth."""
    import rig.diagnose.noise as noise

    monkeypatch.setattr(noise, "_without_high_harmonics", lambda x, n_periods, k_max: x)
    assert float(np.median(_staircase_ratios())) > 5.0
