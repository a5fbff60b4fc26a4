"""The measured noise of the chain, per run and per residual component, estimated from the data.

For each record, the harmonic fit of the model package leaves a residual
(what harmonics 1..10 and the constant do not hold). Its spectrum in the
bins next to harmonic k (the window holds whole periods, so harmonic k sits
at bin k n_p) is the noise that lies on harmonic k: each of Re and Im of the
harmonic's least-squares estimate has the variance mean(|2X/N|^2)/2 of those
bins. (The residual's plain standard deviation would count the staircase of
the PLC's 1 kHz outputs, which lies far from harmonics 1-3 and does not
disturb them: it overstated the noise 50x.) Converted to displacement
(divided by (k w)^2 for acceleration, k w for velocity) and taken relative to
|H1|, that is the noise of ln|H1| and of arg H1 (both in the same unit:
relative = radians) and of the shape D_k of harmonics 2 and 3 (residuals.py).

A floor (``FLOOR``) is added in quadrature: the model's own numerical accuracy
and the emulation of a record are not better than 0.05 % / 0.03 degrees, so a
noise-free record cannot weight a component infinitely.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rig.model.metrics import Harmonics, analysis_window

# Natural units: relative amplitude, radians, fraction of the fundamental.
FLOOR = np.array([5e-4, 5e-4, 5e-4, 5e-4, 5e-4, 5e-4])


def record_noise(rec, h: Harmonics, frequency_hz: float, run_duration_s: float, periods: int) -> np.ndarray | None:
    """Standard errors (6 components, natural units) of one run's residual components, or None."""
    try:
        t = np.asarray(rec.t, dtype=float)
        y = np.asarray(rec.values, dtype=float)
        quantity = rec.quantity
    except AttributeError:
        return None
    t0, t1 = analysis_window(frequency_hz, run_duration_s, periods)
    eps = 1e-9 * max(abs(t1), 1.0)
    sel = (t >= t0 - eps) & (t < t1 - eps)
    ts, ys = t[sel], y[sel]
    if ts.size < 50:
        return None
    w = 2 * math.pi * frequency_hz
    k = np.arange(1, len(h.coeffs) + 1)
    conv = {"displacement": np.ones(k.size), "velocity": 1j * k * w, "acceleration": -((k * w) ** 2)}.get(quantity)
    if conv is None:
        return None
    yk = h.coeffs * conv
    fitted = np.real(np.exp(1j * w * np.multiply.outer(ts, k)) @ yk)
    res = ys - fitted
    res = res - res.mean()
    # Local noise: the residual's spectrum in the bins next to each harmonic (the window holds
    # n_p whole periods, so harmonic k sits at bin k n_p); each of Re and Im of a harmonic
    # estimate has the variance mean(|2X/N|^2)/2 of those bins for locally white noise.
    n = ts.size
    n_p = max(1, int(round((t1 - t0) * frequency_hz)))
    X = 2.0 * np.fft.rfft(res) / n
    a1 = abs(h.coeffs[0])
    if not a1 > 0:
        return None
    out = []
    for kk in (1, 2, 3):
        centre = kk * n_p
        bins = [b for b in (centre - 2, centre - 1, centre + 1, centre + 2) if 0 < b < X.size]
        if not bins:
            return None
        se = math.sqrt(float(np.mean(np.abs(X[bins]) ** 2)) / 2.0)
        out.append(se / abs(conv[kk - 1]) / a1 if kk <= len(conv) else se / abs(conv[0]) / a1)
    s1, s2, s3 = out
    return np.array([s1, s1, s2, s2, s3, s3])


def weights(runs: Sequence, tolerance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(W, sigma): W[i, c] multiplies the tolerance-unit residual to give units of the chain's noise.

    sigma[i, c] is the total standard error in natural units (measured noise
    and floor in quadrature). Runs without a record (harmonics given directly)
    take the median noise of the others, or the floor alone.
    """
    meas = [getattr(r, "noise", None) for r in runs]
    known = np.array([m for m in meas if m is not None]) if any(m is not None for m in meas) else None
    typical = np.median(known, axis=0) if known is not None else np.zeros(6)
    sig = np.array([m if m is not None else typical for m in meas])
    sigma = np.sqrt(sig**2 + FLOOR[None, :] ** 2)
    return tolerance[None, :] / sigma, sigma
