"""Joint fit of a set of causes by simulation: Levenberg-Marquardt, leave one frequency out, intervals.

All parameters of all causes in a set are fitted together in the fit
coordinates z (causes.py), on the residuals weighted by the chain's noise.
The Jacobian is taken by finite differences of exact model runs. Each step
is a generator (evaluate.py) so that many fits share each batch of runs.

* ``lm``: from a start, damped Gauss-Newton steps (three damping values tried
  in one batch) until the sum of squares stops falling.
* ``lofo``: for each frequency, one Gauss-Newton step from the full optimum on
  the other frequencies' runs, then the held-out runs simulated exactly at
  that value: the validated (held-out) residual.
* ``profile``: the 95 % interval of every parameter by profile likelihood
  over the others: the threshold is chi2(1, 0.95) times the residual variance
  (at least the noise's), the others are re-fitted (Gauss-Newton on the
  Jacobian) at each trial end, which is simulated exactly; an end is moved out
  until the profile crosses the threshold. A chain bias of ``CHAIN_BIAS_FACTOR``
  times the chain's constants (gain, constant phase) and a chain delay up to
  ``chain_bias.DELAY_MAX_S``, each propagated through the Jacobian, are added.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from rig.diagnose import chain_bias
from rig.diagnose.causes import Cause, Param
from rig.diagnose.evaluate import Eval, Request
from rig.diagnose.residuals import CHAIN

CHI2_95 = 3.841458820694124
FD_STEP = 0.004  # finite-difference step, fraction of the z range
CHAIN_BIAS_FACTOR = 3.0  # the interval holds a systematic chain bias up to 3x the chain's constants
MAX_ITER = 8


@dataclass
class JointFit:
    causes: tuple[Cause, ...]
    z: np.ndarray
    ev: Eval | None  # exact evaluation at z on the fitted runs
    J: np.ndarray | None = None  # (n*6, k) Jacobian of the weighted residual at z
    heldout_Rw: np.ndarray | None = None  # (n, 6) held-out residuals (weighted)
    heldout_R: np.ndarray | None = None  # the same in tolerance units
    fold_z: dict = field(default_factory=dict)
    interval_z: list = field(default_factory=list)  # per parameter [lo, hi]
    at_bound: list = field(default_factory=list)  # per parameter: list of "low"/"high"
    interval_detail: list = field(default_factory=list)
    iterations: int = 0
    lin_ss: float = math.nan  # a probe, not a fit (search.probe_without): the re-fit's predicted sum of squares

    @property
    def params(self) -> list[Param]:
        return [q for c in self.causes for q in c.params]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.causes)

    @property
    def k(self) -> int:
        return len(self.z)

    @property
    def ss(self) -> float:
        return self.ev.ss if self.ev is not None else math.inf

    def values(self, z=None) -> dict[str, float]:
        z = self.z if z is None else z
        return {q.field: q.from_z(float(zz)) for q, zz in zip(self.params, z)}

    def validated_w(self) -> float:
        return float(np.sqrt(np.mean(self.heldout_Rw**2))) if self.heldout_Rw is not None else math.nan

    def validated_tol(self) -> float:
        return float(np.sqrt(np.mean(self.heldout_R**2))) if self.heldout_R is not None else math.nan


def assignment(params: Sequence[Param], z) -> dict[str, float]:
    return {q.field: q.from_z(float(zz)) for q, zz in zip(params, z)}


def _clip(params: Sequence[Param], z) -> np.ndarray:
    return np.array([q.clip(float(zz)) for q, zz in zip(params, z)])


def _fd_points(params: Sequence[Param], z: np.ndarray) -> list[np.ndarray]:
    pts = []
    for j, q in enumerate(params):
        lo, hi = q.z_bounds
        h = FD_STEP * (hi - lo)
        zz = z.copy()
        zj = q.clip(z[j] + h) if z[j] + h <= hi else q.clip(z[j] - h)
        if abs(zj - z[j]) < 1e-12:  # the snap removed the step (spool lag near 0): go to its first runnable value
            zj = q.to_z(q.min_positive) if q.min_positive > 0 else q.clip(z[j] - h)
        zz[j] = zj
        pts.append(zz)
    return pts


def _jacobian(base: Eval, z: np.ndarray, pts: list[np.ndarray], evs: list[Eval]) -> np.ndarray:
    r0 = base.Rw.ravel()
    cols = []
    for j, (zz, ev) in enumerate(zip(pts, evs)):
        dz = zz[j] - z[j]
        cols.append((ev.Rw.ravel() - r0) / dz if ev.valid and dz != 0 else np.zeros_like(r0))
    return np.column_stack(cols) if cols else np.zeros((r0.size, 0))


def _step(J: np.ndarray, r: np.ndarray, lam: float) -> np.ndarray:
    A = J.T @ J
    d = np.diag(A).copy()
    d[d <= 0] = 1.0
    return np.linalg.solve(A + lam * np.diag(d) + 1e-12 * np.eye(len(d)), -J.T @ r)


def lm(causes: Sequence[Cause], z0, runs: list[int] | None = None, max_iter: int = MAX_ITER):
    """Generator: Levenberg-Marquardt from z0; returns a JointFit (J at the optimum)."""
    causes = tuple(causes)
    params = [q for c in causes for q in c.params]
    z = _clip(params, np.asarray(z0, dtype=float))
    (cur,) = yield [Request(assignment(params, z), runs)]
    if not cur.valid or not params:
        fit = JointFit(causes, z, cur)
        if params and cur.valid:
            pass
        return fit
    lam = 1e-2
    J = None
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is reported after the loop
        pts = _fd_points(params, z)
        evs = yield [Request(assignment(params, p), runs) for p in pts]
        J = _jacobian(cur, z, pts, evs)
        r = cur.Rw.ravel()
        lams = (lam / 5, lam * 5)
        cands = [_clip(params, z + _step(J, r, lm_)) for lm_ in lams]
        trial = yield [Request(assignment(params, c), runs) for c in cands]
        best = min(range(len(lams)), key=lambda i: trial[i].ss)
        if trial[best].ss < cur.ss:
            drop = cur.ss - trial[best].ss
            moved = float(np.max(np.abs(cands[best] - z) / np.array([max(q.z_bounds[1] - q.z_bounds[0], 1e-12) for q in params])))
            z, cur = cands[best], trial[best]
            lam = max(lams[best] / 3, 1e-6)
            if drop < max(1e-4 * cur.ss, 0.05) or moved < 1e-5:  # 0.05 noise units^2: nothing a decision sees
                break
        else:
            lam = lams[-1] * 10
            if lam > 1e6:
                break
    # Jacobian at the optimum (for the held-out steps and the intervals)
    pts = _fd_points(params, z)
    evs = yield [Request(assignment(params, p), runs) for p in pts]
    J = _jacobian(cur, z, pts, evs)
    return JointFit(causes, z, cur, J, iterations=it)


def lofo(fit: JointFit, fold_of: np.ndarray, all_runs: list[int]):
    """Generator: held-out residual of every run, the set refitted without its frequency."""
    n = len(all_runs)
    if fit.ev is None or not fit.ev.valid:
        fit.heldout_Rw = np.full((n, 6), 1e3)
        fit.heldout_R = np.full((n, 6), 1e3)
        return fit
    if fit.k == 0:
        fit.heldout_Rw, fit.heldout_R = fit.ev.Rw.copy(), fit.ev.R.copy()
        return fit
    params = fit.params
    r = fit.ev.Rw
    folds = sorted(set(int(x) for x in fold_of))
    reqs, zs = [], []
    for f in folds:
        train = np.repeat(fold_of != f, 6)
        Jt, rt = fit.J[train], r.ravel()[train]
        zf = _clip(params, fit.z + _step(Jt, rt, 1e-6))
        zs.append(zf)
        held = [all_runs[i] for i in range(n) if fold_of[i] == f]
        reqs.append(Request(assignment(params, zf), held))
    evs = yield reqs
    Rw, R = np.zeros((n, 6)), np.zeros((n, 6))
    for f, zf, ev in zip(folds, zs, evs):
        idx = [i for i in range(n) if fold_of[i] == f]
        Rw[idx] = ev.Rw if ev.valid else 1e3
        R[idx] = ev.R if ev.valid else 1e3
        fit.fold_z[f] = zf
    fit.heldout_Rw, fit.heldout_R = Rw, R
    return fit


def _conditional(fit: JointFit, j: int, zj: float) -> np.ndarray:
    """The others re-fitted (one Gauss-Newton step on the Jacobian) with parameter j held at zj."""
    z = fit.z.copy()
    z[j] = zj
    others = [i for i in range(fit.k) if i != j]
    if others:
        Jo = fit.J[:, others]
        r = fit.ev.Rw.ravel() + fit.J[:, j] * (zj - fit.z[j])
        z[others] = z[others] + _step(Jo, r, 1e-6)
    return _clip(fit.params, z)


def profile(fit: JointFit, W: np.ndarray, frequencies_hz=None, rounds: int = 3):
    """Generator: 95 % profile-likelihood interval of every parameter (see module docstring).

    ``frequencies_hz`` (one per run of the evaluator) adds the chain's timing bias (up to
    chain_bias.DELAY_MAX_S) to the chain-bias term; without it only gain and a constant phase."""
    params = fit.params
    k = fit.k
    fit.interval_z, fit.at_bound, fit.interval_detail = [], [], []
    if k == 0 or fit.ev is None or not fit.ev.valid:
        return fit
    S0 = fit.ss
    n_obs = fit.ev.Rw.size
    s2 = max(1.0, S0 / max(n_obs - k, 1))
    thr = CHI2_95 * s2
    A = fit.J.T @ fit.J
    try:
        cov = np.linalg.inv(A + 1e-12 * np.eye(k))
    except np.linalg.LinAlgError:
        cov = np.diag(1.0 / np.maximum(np.diag(A), 1e-300))
    wald = np.sqrt(np.maximum(np.diag(cov) * thr, 1e-16))
    # ends[j][side] = current offset from z (positive numbers)
    off = [[float(wald[j]), float(wald[j])] for j in range(k)]
    done = [[False, False] for _ in range(k)]
    for _ in range(rounds):
        reqs, meta = [], []
        for j, q in enumerate(params):
            lo, hi = q.z_bounds
            for side, sgn in ((0, -1.0), (1, 1.0)):
                if done[j][side]:
                    continue
                zj = fit.z[j] + sgn * off[j][side]
                if zj <= lo or zj >= hi:
                    off[j][side] = (fit.z[j] - lo) if side == 0 else (hi - fit.z[j])
                    done[j][side] = True
                    continue
                zc = _conditional(fit, j, zj)
                reqs.append(Request(assignment(params, zc), None))
                meta.append((j, side))
        if not reqs:
            break
        evs = yield reqs
        for (j, side), ev in zip(meta, evs):
            dS = ev.ss - S0 if ev.valid else math.inf
            if dS >= thr:
                done[j][side] = True
            else:  # the profile is flatter than the quadratic: move the end out
                grow = math.sqrt(thr / max(dS, thr / 16))
                off[j][side] *= min(max(grow, 1.2), 4.0)
    # a chain bias of CHAIN_BIAS_FACTOR x the constants, through the Jacobian
    W = W[fit.ev.runs]
    shift = np.zeros(k)
    for comp in (0, 1):
        b = np.zeros_like(fit.ev.Rw)
        b[:, comp] = CHAIN_BIAS_FACTOR * CHAIN[comp] * W[:, comp]
        shift += np.abs(cov @ (fit.J.T @ b.ravel()))
    if frequencies_hz is not None:  # a timing bias of the chain: a phase growing with frequency
        f = np.asarray(frequencies_hz, dtype=float)[fit.ev.runs]
        delay = chain_bias.columns(W, f)[:, 1] * chain_bias.DELAY_MAX_S
        shift += np.abs(cov @ (fit.J.T @ delay))
    for j, q in enumerate(params):
        lo_b, hi_b = q.z_bounds
        lo = fit.z[j] - off[j][0] - shift[j]
        hi = fit.z[j] + off[j][1] + shift[j]
        flags = []
        if lo <= lo_b + 1e-12:
            lo, flags = lo_b, flags + ["low"]
        if hi >= hi_b - 1e-12:
            hi, flags = hi_b, flags + ["high"]
        fit.interval_z.append([lo, hi])
        fit.at_bound.append(flags)
        fit.interval_detail.append({"wald_half_width_z": float(wald[j]), "profile_z": [float(fit.z[j] - off[j][0]), float(fit.z[j] + off[j][1])],
                                    "chain_bias_shift_z": float(shift[j]), "residual_variance": s2, "threshold": thr})
    return fit
