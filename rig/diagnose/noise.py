"""The measured noise of the chain, per run and per residual component, estimated from the data.

The estimate must not be fooled by anything slow in the
record. A harmonic fit leaves in its residual whatever its own regressors
(harmonics, a constant, a trend for displacement) do not hold: the slow
motion of the piston's mean position (creep of an asymmetric cylinder, a mean
that settles after the start, an offset that drifts in a velocity record)
and mains hum. Their spectra reach the bins next to harmonic 1 and were read
as noise (11-13 % instead of 0.05 %). Here the residual is taken from a wider
regression fitted for the noise estimate only:

- harmonics 1..K of the run (the record's own quantity),
- Legendre polynomials of degree 0..``TREND_DEGREE`` over the window (drift,
  creep, settling: anything slow),
- cosine and sine at each mains line (``MAINS_HZ`` x 1..``MAINS_LINES``) below
  Nyquist that lies at least ``HUM_GUARD_BINS`` bins from every harmonic (a
  line on a harmonic cannot be told from it: that run is an outlier's case,
  outliers.py, not a noise's);
- and, by projection (two FFTs, ``_without_high_harmonics``), every harmonic above
  K up to Nyquist: an acceleration record's high harmonics (the PLC's staircase)
  would otherwise leak through the trend's broadband columns into the low bins.

The noise on harmonic k is then the residual's spectrum in the bins
``k n_p +- 1..max(BINS, n_p - 1)`` next to it (never a harmonic's own bin) (the window holds n_p whole periods, so
harmonic k sits at bin k n_p), hum bins left out. Each bin's power is divided
by what the regression left of white noise there (1 - |Q^H e_b|^2 / n, Q an
orthonormal basis of the regressors, e_b the bin's Fourier vector), so the
polynomial's absorbing of the low bins does not bias the estimate down; bins
it leaves less than ``MIN_KEPT`` of are not used. A bin more than
``LINE_FACTOR`` x the mean of the others is a line (an unknown disturbance at
one frequency): it is fitted as one more regressor and left out (up to
``MAX_LINES``), so neither it nor what the trend makes of it counts. Each of Re and Im of a
harmonic's least-squares estimate has the variance mean(|2X/N|^2)/2 of the
bins for locally white noise. (The residual's plain standard deviation would
count the staircase of the PLC's 1 kHz outputs, far from harmonics 1-3: 50x
too much.) Converted to displacement (divided by (k w)^2 for acceleration,
k w for velocity) and taken relative to |H1|, that is the noise of ln|H1| and
of arg H1 (same unit: relative = radians) and of the shape D_k of harmonics 2
and 3 (residuals.py).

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
TREND_DEGREE = 4  # Legendre degree 0..4 over the window: drift, creep, settling
MAINS_HZ = 50.0
MAINS_LINES = 3  # 50, 100, 150 Hz
HUM_GUARD_BINS = 0.5  # a mains line closer than this to a harmonic is not fitted apart from it
BINS = 3  # bins on each side of a harmonic (at least; up to the next harmonic's bin)
MIN_KEPT = 0.25  # a bin the regression leaves less of white noise than this is not used
MAX_LINES = 3  # unknown lines fitted at most
LINE_FACTOR = 30.0  # a bin this many times the mean of the others is a line, dropped (white noise: < 0.5 % of runs)


def _design(ts: np.ndarray, frequency_hz: float, k_max: int, t_window: float, fs: float,
            extra_hz: Sequence[float] = ()) -> tuple[np.ndarray, list[float]]:
    """(regressors (n, m), the lines fitted in Hz: mains lines apart from the harmonics, and ``extra_hz``)."""
    w = 2 * math.pi * frequency_hz
    k = np.arange(1, k_max + 1)
    ph = w * np.multiply.outer(ts, k)
    x = 2.0 * (ts - ts[0]) / max(ts[-1] - ts[0], 1e-12) - 1.0
    cols = [np.polynomial.legendre.legval(x, np.eye(TREND_DEGREE + 1)[d]) for d in range(TREND_DEGREE + 1)]
    lines = []
    for m in range(1, MAINS_LINES + 1):
        fl = m * MAINS_HZ
        if fl >= fs / 2:
            break
        bins_off = np.abs(fl / frequency_hz - np.arange(1, int(fl / frequency_hz) + 2)) * frequency_hz * t_window
        if np.min(bins_off) < HUM_GUARD_BINS:
            continue
        lines.append(fl)
    lines += list(extra_hz)
    for fl in lines:
        cols += [np.cos(2 * math.pi * fl * ts), np.sin(2 * math.pi * fl * ts)]
    a = np.column_stack(cols + [np.cos(ph), np.sin(ph)])
    return a, lines


def _without_high_harmonics(x: np.ndarray, n_periods: int, k_max: int) -> np.ndarray:
    """``x`` (n,) or (n, m) with its content at every harmonic above ``k_max`` removed (the FFT bins
    at multiples of ``n_periods`` beyond ``k_max n_periods``: the window holds whole periods).

    Equivalent to having every harmonic up to Nyquist among the regressors, at the cost of two FFTs:
    an acceleration record holds strong high harmonics (the PLC's 1 kHz staircase, periodic with the
    run), and the trend's broadband columns otherwise fit part of them and spill it into the bins next
    to harmonic 1 (a 2-period window read 6 % of noise where there was 0.03 %). A bin vector away from
    the harmonics is unchanged by this projection, so the bins' white-noise correction holds as it is."""
    n = x.shape[0]
    spec = np.fft.rfft(x, axis=0)
    spec[(k_max + 1) * n_periods::n_periods] = 0.0
    return np.fft.irfft(spec, n=n, axis=0)


class _Regression:
    """Least squares on the columns of ``a`` through the Gram matrix, with einsum (no BLAS call: on
    a loaded machine BLAS threads make a 1000 x 30 product 1000x slower; the columns are nearly
    orthogonal, so the Gram matrix is well conditioned)."""

    def __init__(self, a: np.ndarray):
        self.a = a
        self.g_inv = np.linalg.inv(np.einsum("ij,ik->jk", a, a))

    def coef(self, y: np.ndarray) -> np.ndarray:
        return self.g_inv @ np.einsum("ij,i->j", self.a, y)

    def residual(self, y: np.ndarray) -> np.ndarray:
        return y - np.einsum("ij,j->i", self.a, self.coef(y))

    def leverage(self, v: np.ndarray) -> np.ndarray:
        """|P v_b|^2 for each row v_b of ``v`` (B, n): the part of v_b the regressors hold."""
        av = np.einsum("bi,ij->bj", v, self.a)
        return np.einsum("bj,jk,bk->b", av, self.g_inv, av)


def _bin_power(res: np.ndarray, reg: _Regression, bins: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(|2X_b/n|^2, the share of white noise the regression leaves at bin b) for each bin."""
    n = res.size
    j = np.arange(n)
    arg = 2 * math.pi * np.multiply.outer(np.asarray(bins, dtype=float), j) / n  # (B, n)
    c, s = np.cos(arg), np.sin(arg)
    X = 2.0 * (np.einsum("bi,i->b", c, res) - 1j * np.einsum("bi,i->b", s, res)) / n
    kept = 1.0 - (reg.leverage(c) + reg.leverage(s)) / n
    return np.abs(X) ** 2, kept


def spectrum_noise(ts: np.ndarray, ys: np.ndarray, frequency_hz: float, n_periods: int, k_max: int,
                   fs: float) -> tuple[list[float], dict[float, float]] | None:
    """(standard error of Re (= of Im) of harmonics 1, 2, 3 of ``ys`` (its own quantity), the
    amplitude of each mains line fitted apart from the harmonics), or None.

    A bin next to a harmonic that holds more than ``LINE_FACTOR`` x the mean of the
    others is a line (a disturbance at one frequency): it is fitted as a further
    regressor (so the trend does not smear it into the low bins) and left out; up to
    ``MAX_LINES`` such lines, found one round at a time."""
    n = ts.size
    t_window = n / fs
    reach = max(BINS, n_periods - 1)
    found: list[float] = []
    ys = _without_high_harmonics(ys, n_periods, k_max)
    for _round in range(MAX_LINES + 1):
        a, lines = _design(ts, frequency_hz, k_max, t_window, fs, found)
        if n < a.shape[1] + 10:
            return None
        reg = _Regression(_without_high_harmonics(a, n_periods, k_max))
        res = reg.residual(ys)
        line_bins = [fl * t_window for fl in lines]
        out, new = [], []
        for kk in (1, 2, 3):
            centre = kk * n_periods
            cand = [centre + s * d for d in range(1, reach + 1) for s in (-1, 1)]
            cand = [b for b in cand if 0 < b < n // 2 and b % n_periods and all(abs(b - lb) >= 1.0 for lb in line_bins)]
            if not cand:
                return None
            p, kept = _bin_power(res, reg, cand)
            ok = kept >= MIN_KEPT
            if not np.any(ok):
                return None
            pa, ca, ba = p[ok], kept[ok], np.asarray(cand)[ok]
            r = pa / ca
            if r.size > 2:
                i = int(np.argmax(r))
                if r[i] > LINE_FACTOR * float(np.delete(r, i).mean()):
                    new.append(float(ba[i]) / t_window)
            out.append(math.sqrt(float(pa.sum() / ca.sum()) / 2.0))
        new = sorted(set(new))
        if not new or len(found) >= MAX_LINES:
            break
        found += new[: MAX_LINES - len(found)]
    coef = reg.coef(ys)
    off = TREND_DEGREE + 1
    mains = {fl: float(math.hypot(coef[off + 2 * i], coef[off + 2 * i + 1]))
             for i, fl in enumerate(lines) if fl not in found}
    return out, mains


def record_noise(rec, h: Harmonics, frequency_hz: float, run_duration_s: float, periods: int) -> np.ndarray | None:
    """Standard errors (6 components, natural units) of one run's residual components, or None."""
    got = record_noise_and_hum(rec, h, frequency_hz, run_duration_s, periods)
    return None if got is None else got[0]


def record_noise_and_hum(rec, h: Harmonics, frequency_hz: float, run_duration_s: float,
                         periods: int) -> tuple[np.ndarray, dict] | None:
    """(``record_noise``, {"quantity", "lines": {mains line Hz: amplitude in the record's unit}}), or None."""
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
    a1 = abs(h.coeffs[0])
    if not a1 > 0:
        return None
    fs = float(getattr(rec, "sample_rate_hz", 0.0) or 1.0 / float(np.median(np.diff(ts))))
    n_p = max(1, int(round((t1 - t0) * frequency_hz)))
    got = spectrum_noise(ts, ys, frequency_hz, n_p, len(h.coeffs), fs)
    if got is None:
        return None
    se, mains = got
    s1, s2, s3 = (s / abs(conv[i]) / a1 if i < len(conv) else s / abs(conv[0]) / a1 for i, s in enumerate(se))
    return np.array([s1, s1, s2, s2, s3, s3]), {"quantity": quantity, "lines": mains, "n_periods": n_p, "std": float(np.std(ys))}


def mains_on_harmonics(frequency_hz: float, n_periods: int, fs: float = math.inf) -> dict[int, float]:
    """{harmonic k (1-3): the mains line it lies on (closer than ``HUM_GUARD_BINS`` bins)}."""
    out = {}
    for m in range(1, MAINS_LINES + 1):
        fl = m * MAINS_HZ
        if fl >= fs / 2:
            break
        for kk in (1, 2, 3):
            if abs(kk * frequency_hz - fl) * n_periods / frequency_hz < HUM_GUARD_BINS:
                out[kk] = fl
    return out


def with_hum(runs: Sequence) -> list:
    """The runs, those with a mains line on harmonic 1, 2 or 3 given the hum as noise there.

    Hum on a harmonic cannot be told from the motion in that run; its size can be
    measured in the others, where the line lies apart from the harmonics and is
    fitted (``spectrum_noise``). Whether the pickup is of a fixed size (mains into
    the cable) or grows with the signal (through the conditioning, the valve
    drive) is not known, so the larger of the two is taken: the median amplitude
    of the others (same quantity), and their median amplitude relative to their
    record's standard deviation times this record's. It becomes, per Re and Im, a
    standard error of amplitude/sqrt(2) on that harmonic (hum of known size and
    unknown phase), in quadrature with the noise;
    each such run gets a note saying so (outliers.py, the veto)."""
    import dataclasses

    pooled: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for r in runs:
        hum = getattr(r, "hum", None)
        if hum:
            for fl, amp in hum["lines"].items():
                pooled.setdefault((hum["quantity"], fl), []).append((amp, amp / hum["std"] if hum["std"] > 0 else 0.0))
    out = []
    for r in runs:
        hum = getattr(r, "hum", None)
        if not hum or r.noise is None:
            out.append(r)
            continue
        w = 2 * math.pi * r.frequency_hz
        a1 = abs(r.harmonics.coeffs[0])
        noise = np.array(r.noise, dtype=float)
        notes = list(getattr(r, "notes", ()))
        for kk, fl in mains_on_harmonics(r.frequency_hz, hum["n_periods"]).items():
            amps = pooled.get((hum["quantity"], fl))
            if not amps:
                continue
            conv = {"displacement": 1.0, "velocity": kk * w, "acceleration": (kk * w) ** 2}[hum["quantity"]]
            size = max(float(np.median([x for x, _ in amps])), float(np.median([y for _, y in amps])) * hum["std"])
            rel = size / conv / a1
            c = slice(2 * (kk - 1), 2 * kk)
            noise[c] = np.sqrt(noise[c] ** 2 + rel**2 / 2.0)
            notes.append(f"harmonic {kk} ({kk * r.frequency_hz:g} Hz) lies on the {fl:g} Hz mains line: the hum the other "
                         f"runs carry there ({100 * rel:.2g} % of this run's fundamental) cannot be told from the motion")
        out.append(dataclasses.replace(r, noise=noise, notes=tuple(notes)))
    return out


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
