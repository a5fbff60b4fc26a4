"""Periodic displacement and the paper's gains (spec model.md §5).

The same code reduces simulated states and measured records, so simulated and
measured bias gain are computed by one definition.

Conventions:
- Harmonic k of displacement is the complex number h_k with
  x̃(t) = Σ_k Re(h_k e^{j k ω t}), t = 0 at sample 0 of the command table.
- The analysis window skips the 4 settling periods and ends where the run
  ends, half-open: [4/f, min(N/f, T)) with T the played length
  round(N/(f Ts))·Ts (``analysis_window``).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from rig.errors import MetricsError
from rig.model.table import DEFAULT_PERIODS, SETTLING_PERIODS

N_HARMONICS = 10
POINTS_PER_PERIOD = 400
QUANTITIES = ("displacement", "velocity", "acceleration")


@dataclass(frozen=True)
class Harmonics:
    """Displacement harmonics 1..K of one run at fundamental ``frequency_hz``."""

    frequency_hz: float
    coeffs: np.ndarray  # complex, coeffs[k-1] is harmonic k, in metres
    # Simulated runs only (docs/model.md, "Cavitation"): the time the run spent with a
    # chamber at 0 Pa (a void), and the largest void volume. A run with cavitated_s > 0
    # is set partly by the cavitation law, not only by the flows a fit is after.
    cavitated_s: float = 0.0
    max_void_m3: float = 0.0
    # Simulated runs only (docs/model.md, "The tee's margin"): the largest tee ratio eps of either
    # valve and the largest main-pipe velocity head / (p_s - p_j) the run reached (rig.model.tee).
    tee_eps: float = 0.0
    tee_head: float = 0.0

    @property
    def cavitated(self) -> bool:
        return self.cavitated_s > 0.0

    @property
    def tee(self):
        """The run's TeeCredibility (rig.model.tee)."""
        from rig.model.tee import TeeCredibility

        return TeeCredibility(self.tee_eps, self.tee_head)

    def evaluate(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        w = 2 * np.pi * self.frequency_hz
        k = np.arange(1, len(self.coeffs) + 1)
        return np.real(np.exp(1j * w * np.multiply.outer(t, k)) @ self.coeffs)

    def one_period(self, n: int = POINTS_PER_PERIOD) -> tuple[np.ndarray, np.ndarray]:
        """(t, x̃) on ``n`` points of one period starting at t = 0."""
        t = np.arange(n) / (n * self.frequency_hz)
        return t, self.evaluate(t)

    def amplitude(self, k: int = 1) -> float:
        return float(abs(self.coeffs[k - 1])) if k <= len(self.coeffs) else 0.0

    def phase_deg(self, k: int = 1) -> float:
        return float(np.degrees(np.angle(self.coeffs[k - 1])))

    def scaled(self, gain: float) -> "Harmonics":
        return replace(self, coeffs=self.coeffs * gain)

    def delayed(self, delay_s: float) -> "Harmonics":
        """The same periodic signal seen ``delay_s`` later: x(t - tau) has h_k e^{-j k w tau}."""
        k = np.arange(1, len(self.coeffs) + 1)
        return replace(self, coeffs=self.coeffs * np.exp(-1j * k * 2 * np.pi * self.frequency_hz * delay_s))


def analysis_window(frequency_hz: float, run_duration_s: float | None = None, periods: int = DEFAULT_PERIODS) -> tuple[float, float]:
    """The window [4/f, min(N/f, T)): the run's N nominal periods after the 4 settling ones, within what was played.

    The PLC plays round(N/(f Ts)) samples, T = ``run_duration_s``, which ends up
    to half a PLC sample before or after N/f (533 ms for 8 periods at 15 Hz,
    0.33 ms short of 8/15 s). Where T falls short the window ends at T: what
    was never played is never asked of a record (docs/model.md, "Analysis
    window"). Without ``run_duration_s`` the window is the nominal [4/f, N/f).
    A ``run_duration_s`` more than one PLC sample's worth (1 ms) short of N/f
    is not the run of ``periods`` periods and is refused.
    """
    if periods <= SETTLING_PERIODS:
        raise MetricsError(
            f"a run of {periods} periods leaves nothing after the {SETTLING_PERIODS} settling periods"
        )
    t0 = SETTLING_PERIODS / frequency_hz
    t1 = periods / frequency_hz
    if run_duration_s is not None:
        if not run_duration_s >= t1 - 1e-3:
            raise MetricsError(
                f"the run lasts {run_duration_s:.6g} s but {periods} periods at {frequency_hz:g} Hz "
                f"need {t1:.6g} s"
            )
        t1 = min(t1, run_duration_s)
    return t0, t1


def fit_harmonics(
    t,
    y,
    frequency_hz: float,
    window: tuple[float, float],
    quantity: str = "displacement",
    n_harmonics: int = N_HARMONICS,
    sample_rate_hz: float | None = None,
) -> Harmonics:
    """Least-squares harmonic fit of ``y(t)`` in ``window``, returned as displacement.

    Displacement is fitted with a constant and a linear trend (the open-loop
    drift of an asymmetric cylinder); velocity and acceleration with a
    constant only. Harmonic k of velocity is divided by jkω, of acceleration by
    -(kω)². Harmonics above the record's Nyquist frequency are left out.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1:
        raise MetricsError(f"values must be one-dimensional, got shape {y.shape}")
    return fit_harmonics_many(t, y[:, None], frequency_hz, window, quantity, n_harmonics, sample_rate_hz)[0]


def fit_harmonics_many(
    t,
    ys,
    frequency_hz: float,
    window: tuple[float, float],
    quantity: str = "displacement",
    n_harmonics: int = N_HARMONICS,
    sample_rate_hz: float | None = None,
) -> list[Harmonics]:
    """``fit_harmonics`` for the columns of ``ys`` (n_samples, n_runs) on one time grid, in one solve."""
    if quantity not in QUANTITIES:
        raise MetricsError(f"quantity {quantity!r} is not one of {', '.join(QUANTITIES)}")
    t = np.asarray(t, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    if t.ndim != 1 or ys.ndim != 2 or ys.shape[0] != t.size:
        raise MetricsError(f"time and value arrays differ in shape: {t.shape} vs {ys.shape}")
    if not (np.isfinite(frequency_hz) and frequency_hz > 0):
        raise MetricsError(f"frequency {frequency_hz!r} Hz must be positive")
    t0, t1 = window
    # A relative tolerance keeps a sample that sits on the window start by
    # construction (t0 = k*Ts in floating point) inside it.
    eps = 1e-9 * max(abs(t1), 1.0)
    sel = (t >= t0 - eps) & (t < t1 - eps)
    ts, ysel = t[sel], ys[sel]
    if sample_rate_hz is None:
        if ts.size < 2:
            raise MetricsError("fewer than two samples in the analysis window")
        sample_rate_hz = 1.0 / float(np.median(np.diff(ts)))
    k_max = min(n_harmonics, int(np.floor(sample_rate_hz / 2 / frequency_hz * (1 - 1e-9))))
    if k_max < 1:
        raise MetricsError(
            f"sample rate {sample_rate_hz:g} Hz cannot resolve {frequency_hz:g} Hz (Nyquist)"
        )
    n_cols = 2 * k_max + (2 if quantity == "displacement" else 1)
    if ts.size < n_cols + 2:
        raise MetricsError(
            f"{ts.size} samples in the analysis window [{t0:.6g}, {t1:.6g}) s are too few "
            f"for a fit of {k_max} harmonics"
        )
    if not np.all(np.isfinite(ysel)):
        raise MetricsError("the analysis window holds NaN or infinite values")
    w = 2 * np.pi * frequency_hz
    k = np.arange(1, k_max + 1)
    trend = quantity == "displacement"
    kind, m = _solver(ts, w, k_max, trend)
    coef = m @ ysel if kind == "projector" else np.linalg.lstsq(m, ysel, rcond=None)[0]
    off = 2 if trend else 1
    h = coef[off : off + k_max] - 1j * coef[off + k_max : off + 2 * k_max]  # (k_max, n_runs)
    if quantity == "velocity":
        h = h / (1j * k * w)[:, None]
    elif quantity == "acceleration":
        h = h / (-((k * w) ** 2))[:, None]
    return [Harmonics(float(frequency_hz), h[:, j].copy()) for j in range(h.shape[1])]


# The fit's solver for one time grid, kept for the next fit on the same grid: a diagnosis fits the
# same few grids (one per frequency) thousands of times, and building the design matrix and its
# Gram matrix was 0.85 s of a 4.7 s diagnosis. Keyed on the grid's exact bytes, so only
# an identical grid shares it; at most SOLVER_CACHE_BYTES are kept, the least recently used go first.
SOLVER_CACHE_BYTES = 32 * 2**20
_solvers: OrderedDict[tuple, tuple[str, np.ndarray]] = OrderedDict()
_solver_bytes = 0
_solver_lock = threading.Lock()


def _solver(ts: np.ndarray, w: float, k_max: int, trend: bool) -> tuple[str, np.ndarray]:
    """("projector", P) with coefficients P @ y, or ("lstsq", A) for a poorly conditioned window.

    The columns are a constant, a linear trend about the window's mean time (displacement only),
    then cos and sin of harmonics 1..k_max. They are nearly orthogonal (whole harmonics over whole
    periods), so the Gram matrix is well conditioned and P = (AᵀA)⁻¹Aᵀ is as accurate as an SVD
    solve at a fraction of the cost; lstsq stays as the fallback for a poor window.
    """
    global _solver_bytes
    key = (ts.size, hashlib.blake2b(ts.tobytes(), digest_size=16).digest(), float(w), int(k_max), bool(trend))
    with _solver_lock:
        hit = _solvers.get(key)
        if hit is not None:
            _solvers.move_to_end(key)
            return hit
    phase = w * np.multiply.outer(ts, np.arange(1, k_max + 1))
    cols = [np.ones_like(ts)] + ([ts - ts.mean()] if trend else [])
    a = np.column_stack(cols + [np.cos(phase), np.sin(phase)])
    gram = a.T @ a
    entry = ("projector", np.linalg.solve(gram, a.T)) if np.linalg.cond(gram) < 1e10 else ("lstsq", a)
    entry[1].flags.writeable = False
    with _solver_lock:
        if key not in _solvers and entry[1].nbytes <= SOLVER_CACHE_BYTES:
            _solvers[key] = entry
            _solver_bytes += entry[1].nbytes
            while _solver_bytes > SOLVER_CACHE_BYTES:
                _, (_, old) = _solvers.popitem(last=False)
                _solver_bytes -= old.nbytes
    return entry


@dataclass(frozen=True)
class PointMetrics:
    """The paper's gains (Eqs. 11–13) for one point from its single and dual runs."""

    frequency_hz: float
    amp_single_mm: float
    amp_dual_mm: float
    improvement: float
    peak_bias_gain: float
    bias_gain_max: float
    bias_gain_min: float
    gain_d_max: float
    gain_d_min: float
    phase_t: np.ndarray = field(repr=False)  # 400 points of one period, s
    x_single: np.ndarray = field(repr=False)  # periodic displacement, m
    x_dual: np.ndarray = field(repr=False)
    gain_s: np.ndarray = field(repr=False)
    gain_d: np.ndarray = field(repr=False)
    gain_e: np.ndarray = field(repr=False)  # bias gain

    def summary(self) -> dict:
        """The scalar metrics, with the names of the golden grid."""
        return {
            "amp_single_mm": self.amp_single_mm,
            "amp_dual_mm": self.amp_dual_mm,
            "improvement": self.improvement,
            "peak_bias_gain": self.peak_bias_gain,
            "bias_gain_max": self.bias_gain_max,
            "bias_gain_min": self.bias_gain_min,
            "gain_d_max": self.gain_d_max,
            "gain_d_min": self.gain_d_min,
        }

    def curves(self) -> dict:
        """Everything over one period, as plain lists (for JSON)."""
        return {
            "t_s": self.phase_t.tolist(),
            "x_single_mm": (self.x_single * 1e3).tolist(),
            "x_dual_mm": (self.x_dual * 1e3).tolist(),
            "gain_s": self.gain_s.tolist(),
            "gain_d": self.gain_d.tolist(),
            "bias_gain": self.gain_e.tolist(),
        }


def amplitude(x: np.ndarray) -> float:
    """a(x̃) = (max x̃ − min x̃) / 2."""
    return float((np.max(x) - np.min(x)) / 2)


def point_metrics(single: Harmonics, dual: Harmonics, n: int = POINTS_PER_PERIOD) -> PointMetrics:
    """gain_s, gain_d, bias gain, peak bias gain and improvement for one point."""
    if not np.isclose(single.frequency_hz, dual.frequency_hz, rtol=1e-9):
        raise MetricsError(
            f"single run at {single.frequency_hz:g} Hz and dual run at {dual.frequency_hz:g} Hz are not one point"
        )
    t, xs = single.one_period(n)
    _, xd = dual.one_period(n)
    x_sm = float(np.max(np.abs(xs)))
    if not x_sm > 0:
        raise MetricsError("the single-valve run has no periodic displacement; gains are undefined")
    gain_s = xs / x_sm
    gain_d = (xd - xs) / x_sm
    gain_e = gain_s - gain_d
    a_s, a_d = amplitude(xs), amplitude(xd)
    return PointMetrics(
        frequency_hz=single.frequency_hz,
        amp_single_mm=a_s * 1e3,
        amp_dual_mm=a_d * 1e3,
        improvement=a_d / a_s - 1,
        peak_bias_gain=float(np.max(np.abs(gain_e))),
        bias_gain_max=float(np.max(gain_e)),
        bias_gain_min=float(np.min(gain_e)),
        gain_d_max=float(np.max(gain_d)),
        gain_d_min=float(np.min(gain_d)),
        phase_t=t,
        x_single=xs,
        x_dual=xd,
        gain_s=gain_s,
        gain_d=gain_d,
        gain_e=gain_e,
    )
