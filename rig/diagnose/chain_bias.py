"""A systematic error of the measurement chain as a nuisance of the search (docs/diagnosis.md §4).

The chain (accelerometer calibration, analyser filter, trigger) may read a
little high or low and a little late, by an amount the diagnosis is not told
and no cause of the catalogue stands for: up to ``GAIN_MAX`` (0.45 %, 3x the
chain's 0.15 %) in gain and ``DELAY_MAX_S`` (20 us; 3x the chain's 0.05° at
20 Hz) in timing. Neither needs a simulation: a chain gain g shifts every
run's ln-amplitude by ln g, a chain delay tau every run's phase by
-360° f tau; harmonics 2-3 relative to the fundamental (D_k = H_k |H1|^(k-1) /
H1^k) are unchanged by both.

``refit(fit, W, fold_of)`` re-fits a set of causes with that bounded nuisance,
linearised on the set's Jacobian at its optimum (the nuisance is small, so one
bounded linear least-squares solve is enough), and gives the sum of squares and
the held-out (leave-one-frequency-out) residual with it. The search compares a
set with one more cause against the set without it *both with the nuisance*:
a cause whose help a chain bias would give just as well, also when the other
causes re-adjust around it, is not named.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from rig.diagnose.residuals import TOLERANCE

GAIN_MAX = 0.0045  # |g - 1| of the chain's gain
DELAY_MAX_S = 20e-6  # |tau| of the chain's timing


@dataclass(frozen=True)
class BiasedFit:
    """A set with the chain-bias nuisance (linearised): its fitted gain and delay, SS, held-out RMS."""

    gain: float  # the chain reads (1 + gain) times the truth
    delay_s: float  # the chain's record lags by this
    ss: float  # noise-weighted sum of squares on the fitted runs
    heldout_Rw: np.ndarray  # (n, 6) held-out residuals, noise units
    k: int  # free parameters: the causes' and the nuisance's two

    def validated_w(self) -> float:
        return float(np.sqrt(np.mean(self.heldout_Rw**2)))

    def words(self) -> str:
        return f"a chain gain of {100 * self.gain:+.2f} % and a chain delay of {1e6 * self.delay_s:+.1f} us"


def columns(W: np.ndarray, frequencies_hz) -> np.ndarray:
    """(n*6, 2) change of the noise-weighted residual per unit chain gain (g - 1) and per second of delay."""
    W = np.asarray(W, dtype=float)
    f = np.asarray(frequencies_hz, dtype=float)
    g = np.zeros_like(W)
    d = np.zeros_like(W)
    g[:, 0] = -W[:, 0] / TOLERANCE[0]  # the model read through the chain: residual ln(Hm/(g Hs))
    d[:, 1] = 2 * math.pi * f * W[:, 1] / TOLERANCE[1]  # the model delayed like the record
    return np.column_stack([g.ravel(), d.ravel()])


def _solve(J: np.ndarray, N: np.ndarray, r: np.ndarray, z: np.ndarray, z_lo: np.ndarray, z_hi: np.ndarray):
    """Bounded linear least squares: min |r + J dz + N b|, z + dz within its range, |b| within the chain's."""
    k = J.shape[1]
    A = np.hstack([J, N])
    # scale the columns: the delay column is per second (~1e5 per unit), the gain's per unit
    s = np.linalg.norm(A, axis=0)
    s[s <= 0] = 1.0
    lo = np.concatenate([z_lo - z, [-GAIN_MAX, -DELAY_MAX_S]]) * s
    hi = np.concatenate([z_hi - z, [GAIN_MAX, DELAY_MAX_S]]) * s
    lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)  # z at a bound: no step out of the range
    res = lsq_linear(A / s, -r, bounds=(lo, hi), method="bvls")
    x = res.x / s
    return x[:k], x[k:]


def refit(fit, W: np.ndarray, fold_of: np.ndarray, frequencies_hz) -> BiasedFit | None:
    """``fit`` (a JointFit with its Jacobian and held-out residuals) re-fitted with the chain's nuisance.

    ``W`` (noise weights), ``fold_of`` (held-out fold) and ``frequencies_hz`` are per run of the
    evaluator; ``fit.ev.runs`` picks the fitted ones."""
    if fit.ev is None or not fit.ev.valid or fit.heldout_Rw is None:
        return None
    runs = list(fit.ev.runs)  # W, fold_of and frequencies_hz are per run of the evaluator
    fold_of = np.asarray(fold_of)[runs]
    N = columns(np.asarray(W)[runs], np.asarray(frequencies_hz, dtype=float)[runs])
    r = fit.ev.Rw.ravel()
    k = fit.k
    J = fit.J if (k and fit.J is not None) else np.zeros((r.size, 0))
    z = np.asarray(fit.z, dtype=float)
    bounds = [q.z_bounds for q in fit.params]
    z_lo = np.array([b[0] for b in bounds]) if k else np.zeros(0)
    z_hi = np.array([b[1] for b in bounds]) if k else np.zeros(0)
    dz, b = _solve(J, N, r, z, z_lo, z_hi)
    ss = float(np.sum((r + J @ dz + N @ b) ** 2))
    held = np.array(fit.heldout_Rw, dtype=float, copy=True)
    for f in sorted(set(int(x) for x in fold_of)):
        rows = np.repeat(fold_of == f, 6)
        dz_f, b_f = _solve(J[~rows], N[~rows], r[~rows], z, z_lo, z_hi)
        dz_0 = (fit.fold_z[f] - z) if f in fit.fold_z else np.zeros(k)  # where the exact held-out run was simulated
        idx = np.flatnonzero(fold_of == f)
        held[idx] = (held[idx].ravel() + J[rows] @ (dz_f - dz_0) + N[rows] @ b_f).reshape(len(idx), 6)
    return BiasedFit(float(b[0]), float(b[1]), ss, held, k + 2)


__all__ = ["GAIN_MAX", "DELAY_MAX_S", "BiasedFit", "columns", "refit"]
