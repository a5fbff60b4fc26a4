"""Spec §5's periodic-displacement fit and metrics, this package's own (for its tests)."""

from __future__ import annotations

import math

import numpy as np

SETTLING_PERIODS = 4
HARMONICS = 10


def fit(t: np.ndarray, y: np.ndarray, frequency_hz: float, duration: float, periods: int, quantity: str = "displacement",
        sample_rate: float | None = None) -> np.ndarray:
    """Complex harmonics h_k (k = 1..10) of the periodic displacement, x~(t) = Re(sum h_k e^{jkwt})."""
    w = 2 * math.pi * frequency_hz
    t0 = duration - (periods - SETTLING_PERIODS) / frequency_hz  # the last N - 4 periods (spec §5)
    sel = (t >= t0 - 1e-12) & (t <= duration + 1e-12)
    if sample_rate is not None:
        # the window [t0, duration) of whole periods: drop a sample at the closing instant
        sel &= t < duration - 0.5 / sample_rate
    ts, ys = t[sel], y[sel]
    ks = [k for k in range(1, HARMONICS + 1) if sample_rate is None or k * frequency_hz < sample_rate / 2]
    cols = [np.ones_like(ts)]
    if quantity == "displacement":
        cols.append(ts - ts.mean())
    for k in ks:
        cols += [np.cos(k * w * ts), np.sin(k * w * ts)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), ys, rcond=None)
    off = 2 if quantity == "displacement" else 1
    h = np.zeros(HARMONICS, dtype=complex)
    for i, k in enumerate(ks):
        a, b = coef[off + 2 * i], coef[off + 2 * i + 1]
        hk = a - 1j * b
        if quantity == "acceleration":
            hk = hk / (-(k * w) ** 2)
        elif quantity == "velocity":
            hk = hk / (1j * k * w)
        h[k - 1] = hk
    return h


def waveform(h: np.ndarray, n: int = 400) -> np.ndarray:
    th = 2 * math.pi * np.arange(n) / n
    return np.real(sum(hk * np.exp(1j * (k + 1) * th) for k, hk in enumerate(h)))


def metrics(h_single: np.ndarray, h_dual: np.ndarray) -> dict[str, float]:
    xs, xd = waveform(h_single), waveform(h_dual)
    xsm = float(np.max(np.abs(xs)))
    gain_d = (xd - xs) / xsm
    gain_e = (2 * xs - xd) / xsm
    a_s = (xs.max() - xs.min()) / 2
    a_d = (xd.max() - xd.min()) / 2
    return {"amp_single_mm": a_s * 1e3, "amp_dual_mm": a_d * 1e3, "improvement": a_d / a_s - 1,
            "peak_bias_gain": float(np.max(np.abs(gain_e))), "bias_gain_max": float(gain_e.max()),
            "bias_gain_min": float(gain_e.min()), "gain_d_max": float(gain_d.max()), "gain_d_min": float(gain_d.min())}
