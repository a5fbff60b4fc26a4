"""Fitting the §6 extensions to the measured runs by simulating them.

Every number here comes from model runs (``simulate_batch``) with one
parameter changed; nothing re-implements the physics. The fit of one cause:

1. Screening: a grid of ``GRID_POINTS`` values across the search range,
   simulated with the cause's screening substeps (coarse RK4; its error is
   below 1e-5 relative at ordinary values, docs/diagnosis.md).
2. Refinement: around the minimum of a surrogate (a cubic spline of every
   run's residual over the fit coordinate z through the simulated values),
   three values at the fit substeps; the causes whose sum of squares is within
   ``CONTENDER_FACTOR`` of the best (at most ``MAX_CONTENDERS``) get a second,
   finer round.
3. Leave one frequency out: the parameter is refitted on the other
   frequencies (on the surrogate) and the held-out runs are simulated exactly
   at that value; the validated error is the RMS of those held-out residuals.

All causes' model runs of one stage go into one batch, so both cores stay busy.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq
from scipy.stats import t as student_t

from rig.errors import ConfigError
from rig.model.params import RigParams
from rig.model.simulate import RunSpec, run_spec, simulate_batch
from rig.diagnose.causes import Cause
from rig.diagnose.residuals import CHAIN, N_COMPONENTS, PENALTY, MeasuredRun, residual

GRID_POINTS = 9  # screening values per cause
CONTENDER_FACTOR = 2.0  # causes within this factor of the best sum of squares get the second round,
MAX_CONTENDERS = 3  # at most this many
DENSE = 2001  # surrogate evaluation points across a cause's range
CHI2_95 = 3.841458820694124  # chi-square, 1 degree of freedom, 95 %
BATCH_BYTES = 400e6  # memory budget of one simulate_batch call


# --------------------------------------------------------------------------- batch simulation


@dataclass
class Job:
    """Simulate ``runs`` (indices) with ``params`` at ``substeps``; filled in by Simulator.run."""

    key: str  # accounting: the cause name, or "baseline"
    params: RigParams
    substeps: int
    runs: list[int]
    results: list = field(default_factory=list)


class Simulator:
    """Turns jobs into model runs, batched by run length so every call is balanced on the cores."""

    def __init__(self, runs: Sequence[MeasuredRun], params: RigParams):
        self.runs = list(runs)
        self.params = params
        self.templates: list[RunSpec] = [run_spec(params, r.frequency_hz, r.command_pct, r.mode, r.periods) for r in runs]
        self.seconds: dict[str, float] = {}
        self.model_runs: dict[str, int] = {}
        self.wall_s = 0.0
        self.calls = 0

    def run(self, jobs: Sequence[Job]) -> None:
        t_start = time.perf_counter()
        items: dict[tuple[int, int], list[tuple[Job, int, RunSpec]]] = {}
        for job in jobs:
            job.results = [None] * len(job.runs)
            for pos, i in enumerate(job.runs):
                spec = dataclasses.replace(self.templates[i], params=job.params)
                items.setdefault((job.substeps, spec.n_samples), []).append((job, pos, spec))
        work_by_key: dict[str, float] = {}
        for (substeps, n_samples), group in sorted(items.items()):
            per_run = (n_samples * substeps + 1) * 5 * 8
            chunk = max(2, int(BATCH_BYTES // per_run))
            for k in range(0, len(group), chunk):
                part = group[k : k + chunk]
                hs = simulate_batch([s for _, _, s in part], substeps=substeps, raise_errors=False)
                self.calls += 1
                for (job, pos, _), h in zip(part, hs):
                    job.results[pos] = h
                    work_by_key[job.key] = work_by_key.get(job.key, 0.0) + n_samples * substeps
                    self.model_runs[job.key] = self.model_runs.get(job.key, 0) + 1
        wall = time.perf_counter() - t_start
        self.wall_s += wall
        total = sum(work_by_key.values()) or 1.0
        for key, w in work_by_key.items():  # wall time shared out by integration work
            self.seconds[key] = self.seconds.get(key, 0.0) + wall * w / total


# --------------------------------------------------------------------------- per-cause fit state


@dataclass
class Point:
    """One simulated parameter value of a cause: residuals of all runs."""

    z: float
    substeps: int
    R: np.ndarray  # (n_runs, 6)
    harmonics: list  # per run: Harmonics or an exception
    valid: bool  # no run failed

    @property
    def ss(self) -> float:
        return float(np.sum(self.R**2))


@dataclass
class CauseFit:
    cause: Cause
    points: list[Point] = field(default_factory=list)
    z_best: float = math.nan
    ss_best: float = math.nan
    fold_z: dict[float, float] = field(default_factory=dict)  # held-out frequency -> refitted z
    heldout_R: np.ndarray | None = None  # (n_runs, 6) residuals of each run predicted without its frequency
    full: Point | None = None  # exact simulation of all runs at z_best
    profile: tuple[np.ndarray, np.ndarray] | None = None  # (z, S(z)) on the dense grid
    interval_z: tuple[float, float] = (math.nan, math.nan)
    interval_parts: dict = field(default_factory=dict)
    at_bound: list[str] = field(default_factory=list)
    stage: str = "screening"
    failures: int = 0

    # -- the surrogate over z ------------------------------------------------
    def _usable_points(self) -> list[Point]:
        """Fit-substep points, plus screening points outside their span; valid ones only."""
        fine = [p for p in self.points if p.substeps == self.cause.fit_substeps and p.valid]
        coarse = [p for p in self.points if p.substeps != self.cause.fit_substeps and p.valid]
        if fine:
            lo, hi = min(p.z for p in fine), max(p.z for p in fine)
            span = max(hi - lo, 1e-12)
            coarse = [p for p in coarse if p.z < lo - 0.25 * span or p.z > hi + 0.25 * span]
        pts = sorted(fine + coarse, key=lambda p: p.z)
        out: list[Point] = []
        for p in pts:  # merge near-duplicates (keep the finer integration)
            if out and abs(p.z - out[-1].z) < 1e-9:
                if p.substeps > out[-1].substeps:
                    out[-1] = p
                continue
            out.append(p)
        return out

    def domain(self) -> tuple[float, float]:
        """The contiguous range of valid points around the best one (failed runs bound it)."""
        pts = sorted(self.points, key=lambda p: p.z)
        if not any(p.valid for p in pts):
            return (math.nan, math.nan)
        best = min((p for p in pts if p.valid), key=lambda p: p.ss)
        k = pts.index(best)
        lo = k
        while lo > 0 and pts[lo - 1].valid:
            lo -= 1
        hi = k
        while hi < len(pts) - 1 and pts[hi + 1].valid:
            hi += 1
        return pts[lo].z, pts[hi].z

    def surrogate(self):
        """(z grid, residuals (Z, n_runs, 6)) from a spline through the usable points in the domain."""
        lo, hi = self.domain()
        pts = [p for p in self._usable_points() if lo - 1e-12 <= p.z <= hi + 1e-12]
        if not pts:
            return None
        zs = np.array([p.z for p in pts])
        Rs = np.stack([p.R for p in pts])
        if len(pts) == 1:
            return np.array([zs[0]]), Rs, None
        zg = np.linspace(zs[0], zs[-1], DENSE)
        if len(pts) >= 4:
            spl = CubicSpline(zs, Rs, axis=0)
        else:  # 2 or 3 points: the polynomial through them
            deg = len(pts) - 1
            coef = np.polyfit(zs - zs.mean(), Rs.reshape(len(pts), -1), deg)
            spl = _Poly(coef, zs.mean(), Rs.shape[1:])
        return zg, spl(zg), spl


class _Poly:
    def __init__(self, coef, centre, shape):
        self.coef, self.centre, self.shape = coef, centre, shape

    def __call__(self, z, nu: int = 0):
        z = np.atleast_1d(np.asarray(z, dtype=float)) - self.centre
        c = self.coef
        for _ in range(nu):
            deg = c.shape[0] - 1
            c = c[:-1] * np.arange(deg, 0, -1)[:, None]
        out = np.stack([np.polyval(c[:, j], z) for j in range(c.shape[1])], axis=-1)
        return out.reshape(z.shape + tuple(self.shape))


def _argmin_on(zg: np.ndarray, S: np.ndarray) -> float:
    k = int(np.argmin(S))
    if 0 < k < len(zg) - 1:  # parabolic vertex through the three grid points
        y0, y1, y2 = S[k - 1], S[k], S[k + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            return float(zg[k] + 0.5 * (y0 - y2) / den * (zg[1] - zg[0]))
    return float(zg[k])


# --------------------------------------------------------------------------- the fitter


class Fitter:
    """Fits all causes to the measured runs; see the module docstring."""

    def __init__(self, runs: Sequence[MeasuredRun], params: RigParams, causes: Sequence[Cause], grid_points: int = GRID_POINTS):
        self.runs = list(runs)
        self.params = params
        self.causes = list(causes)
        self.grid_points = grid_points
        self.sim = Simulator(self.runs, params)
        self.n_runs = len(self.runs)
        self.freqs = sorted({r.frequency_hz for r in self.runs})
        self.fold_of = np.array([self.freqs.index(r.frequency_hz) for r in self.runs])
        self.fits = {c.name: CauseFit(c) for c in self.causes}
        self.baseline: Point | None = None
        self.stage_s: dict[str, float] = {}

    # -- helpers --------------------------------------------------------------
    def _params_at(self, cause: Cause, z: float) -> RigParams:
        return self.params.with_updates(**{cause.field: cause.from_z(z)})

    def _point(self, z: float, job: Job) -> Point:
        R = np.stack([residual(self.runs[i].harmonics, h) for i, h in zip(job.runs, job.results)])
        valid = not any(isinstance(h, Exception) for h in job.results) and not np.any(np.abs(R) >= PENALTY)
        return Point(z, job.substeps, R, list(job.results), valid)

    def _simulate_points(self, requests: list[tuple[str, float, int]]) -> None:
        """Simulate all runs at each (cause, z, substeps) and add the points."""
        jobs, meta = [], []
        for name, z, ss in requests:
            c = self.fits[name].cause
            try:
                p = self._params_at(c, z)
            except ConfigError:
                continue
            jobs.append(Job(name, p, ss, list(range(self.n_runs))))
            meta.append((name, z))
        self.sim.run(jobs)
        for (name, z), job in zip(meta, jobs):
            pt = self._point(z, job)
            fit = self.fits[name]
            fit.points.append(pt)
            fit.failures += sum(isinstance(h, Exception) for h in job.results)

    # -- stages ---------------------------------------------------------------
    def run(self) -> None:
        t0 = time.perf_counter()
        base_job = Job("baseline", self.params, 10, list(range(self.n_runs)))
        self.sim.run([base_job])
        self.baseline = self._point(math.nan, base_job)
        self.stage_s["baseline"] = time.perf_counter() - t0

        # Screening grid; an in-range null value is the baseline itself.
        t0 = time.perf_counter()
        req = []
        for c in self.causes:
            lo, hi = c.z_bounds
            for z in np.linspace(lo, hi, self.grid_points):
                req.append((c.name, float(z), c.screen_substeps))
        self._simulate_points(req)
        for c in self.causes:
            # At the null value the extension is off and the run is the baseline (whose
            # 10 substeps meet the golden grid); it serves as the null point of every cause.
            nz = c.null_z()
            if nz is not None:
                fit = self.fits[c.name]
                fit.points = [q for q in fit.points if abs(q.z - nz) > 1e-12]
                fit.points.append(dataclasses.replace(self.baseline, z=nz, substeps=c.fit_substeps))
        self.stage_s["screening"] = time.perf_counter() - t0

        # Refinement round 1 for every cause, round 2 for the contenders.
        t0 = time.perf_counter()
        step = {c.name: (c.z_bounds[1] - c.z_bounds[0]) / (self.grid_points - 1) for c in self.causes}
        self._refine([c.name for c in self.causes], {k: v / 2 for k, v in step.items()})
        ss = {c.name: self._surrogate_min(self.fits[c.name])[1] for c in self.causes}
        best_ss = min(ss.values())
        contenders = [n for n in sorted(ss, key=ss.get) if ss[n] <= CONTENDER_FACTOR * best_ss][:MAX_CONTENDERS]
        self._refine(contenders, {k: v / 8 for k, v in step.items()})
        for name in contenders:
            self.fits[name].stage = "refined twice"
        for c in self.causes:
            if c.name not in contenders:
                self.fits[c.name].stage = "refined once"
        self.stage_s["refinement"] = time.perf_counter() - t0

        # Final surrogate minimum, profile, leave-one-frequency-out, exact runs at the optimum.
        t0 = time.perf_counter()
        for fit in self.fits.values():
            fit.z_best, fit.ss_best = self._surrogate_min(fit)
            fit.z_best = fit.cause.snap(fit.z_best)
            sur = fit.surrogate()
            if sur is not None and sur[2] is not None:
                zg, Rg, _ = sur
                fit.profile = (zg, np.sum(Rg**2, axis=(1, 2)))
        self._validate(contenders)
        self.stage_s["validation"] = time.perf_counter() - t0
        for fit in self.fits.values():
            self._interval(fit)

    def _surrogate_min(self, fit: CauseFit, train: np.ndarray | None = None) -> tuple[float, float]:
        sur = fit.surrogate()
        if sur is None:
            return math.nan, math.inf
        zg, Rg, _ = sur
        per_run = np.sum(Rg**2, axis=2)  # (Z, n_runs)
        S = per_run[:, train].sum(axis=1) if train is not None else per_run.sum(axis=1)
        z = _argmin_on(zg, S)
        z = min(max(z, zg[0]), zg[-1])
        k = int(np.argmin(np.abs(zg - z)))
        return z, float(S[k])

    def _refine(self, names: list[str], h: dict[str, float]) -> None:
        req = []
        for name in names:
            fit = self.fits[name]
            z, _ = self._surrogate_min(fit)
            if not math.isfinite(z):
                continue
            lo, hi = fit.cause.z_bounds
            hh = h[name]
            zz = min(max(z, lo + hh), hi - hh)  # keep the three values inside the range
            have = [p.z for p in fit.points if p.substeps == fit.cause.fit_substeps]
            for cand in (zz - hh, zz, zz + hh, z):
                cand = fit.cause.snap(float(min(max(cand, lo), hi)))
                if all(abs(cand - q) > hh / 20 for q in have):
                    req.append((name, cand, fit.cause.fit_substeps))
                    have.append(cand)
        self._simulate_points(req)

    def _validate(self, contenders: list[str]) -> None:
        """Leave one frequency out, with the held-out runs simulated exactly; exact runs at the optimum."""
        jobs, meta = [], []
        for fit in self.fits.values():
            if not math.isfinite(fit.z_best):
                continue
            c = fit.cause
            for g, f in enumerate(self.freqs):
                train = self.fold_of != g
                zg, _ = self._surrogate_min(fit, train)
                zg = c.snap(zg)
                fit.fold_z[f] = zg
                try:
                    p = self._params_at(c, zg)
                except ConfigError:
                    continue
                idx = [i for i in range(self.n_runs) if self.fold_of[i] == g]
                jobs.append(Job(c.name, p, c.fit_substeps, idx))
                meta.append((fit, "fold", idx))
            if c.name in contenders:
                jobs.append(Job(c.name, self._params_at(c, fit.z_best), c.fit_substeps, list(range(self.n_runs))))
                meta.append((fit, "full", None))
        self.sim.run(jobs)
        for fit in self.fits.values():
            fit.heldout_R = np.full((self.n_runs, N_COMPONENTS), PENALTY)
        for (fit, kind, idx), job in zip(meta, jobs):
            if kind == "fold":
                for i, h in zip(idx, job.results):
                    fit.heldout_R[i] = residual(self.runs[i].harmonics, h)
            else:
                fit.full = self._point(fit.z_best, job)

    def ensure_full(self, names: list[str]) -> None:
        """Exact runs at the optimum for causes that do not have them yet (one batch)."""
        jobs, fits = [], []
        for name in names:
            fit = self.fits[name]
            if fit.full is None and math.isfinite(fit.z_best):
                jobs.append(Job(name, self._params_at(fit.cause, fit.z_best), fit.cause.fit_substeps, list(range(self.n_runs))))
                fits.append(fit)
        if jobs:
            self.sim.run(jobs)
            for fit, job in zip(fits, jobs):
                fit.full = self._point(fit.z_best, job)

    # -- interval --------------------------------------------------------------
    def _interval(self, fit: CauseFit) -> None:
        """95 % interval in z: the wider of profile and jackknife, widened by the chain's systematic error.

        * Profile: S(z) - S_min <= chi2(1, 95 %) * s^2 with s^2 = max(S_min/(n-1), floor^2),
          floor^2 the mean squared chain accuracy per component (data/README.md).
        * Jackknife over the leave-one-frequency-out refits, t-quantile with G-1 degrees of freedom.
        * Chain: the worst shift of the optimum if every residual component were biased by the
          chain accuracy, |dz| <= sum|J_i| c_i / sum J_i^2 (J = dr/dz at the optimum).
        """
        if fit.profile is None or not math.isfinite(fit.z_best):
            return
        zg, S = fit.profile
        n = self.n_runs * N_COMPONENTS
        s2_fit = fit.ss_best / max(n - 1, 1)
        floor2 = float(np.mean(CHAIN**2))
        s2 = max(s2_fit, floor2)
        thr = fit.ss_best + CHI2_95 * s2
        _, _, spl = fit.surrogate()

        def excess(z: float) -> float:
            return float(np.sum(np.asarray(spl(z)) ** 2)) - thr

        # Walk out from the optimum on the dense grid, then solve for the crossing on the spline.
        k = int(np.argmin(np.abs(zg - fit.z_best)))
        ends = []
        for direction in (-1, 1):
            j = k
            while 0 <= j + direction < len(zg) and S[j + direction] <= thr:
                j += direction
            if 0 <= j + direction < len(zg):
                a, b = (zg[j], zg[j + direction])
                inner = a if abs(a - fit.z_best) < abs(b - fit.z_best) else b
                inner = fit.z_best if j == k else inner
                try:
                    ends.append(float(brentq(excess, inner, b) if excess(inner) < 0 < excess(b) else b))
                except ValueError:
                    ends.append(float(b))
            else:
                ends.append(float(zg[j]))
        prof = (min(ends[0], fit.z_best), max(ends[1], fit.z_best))
        folds = np.array([v for v in fit.fold_z.values() if math.isfinite(v)])
        if folds.size >= 2:
            g = folds.size
            se = math.sqrt((g - 1) / g * float(np.sum((folds - folds.mean()) ** 2)))
            jk = float(student_t.ppf(0.975, g - 1)) * se
        else:
            jk = 0.0
        J = np.asarray(spl(fit.z_best, 1)).reshape(self.n_runs, N_COMPONENTS)
        jj = float(np.sum(J**2))
        chain = float(np.sum(np.abs(J) * CHAIN[None, :]) / jj) if jj > 0 else math.inf
        lo = min(prof[0], fit.z_best - jk) - chain
        hi = max(prof[1], fit.z_best + jk) + chain
        zlo, zhi = fit.cause.z_bounds
        fit.at_bound = []
        if lo <= zlo:
            lo = zlo
            fit.at_bound.append("low")
        if hi >= zhi:
            hi = zhi
            fit.at_bound.append("high")
        d_lo, d_hi = self.domain_of(fit)
        if lo < d_lo - 1e-12 or hi > d_hi + 1e-12:  # beyond the values where every run simulates
            lo, hi = max(lo, d_lo), min(hi, d_hi)
        fit.interval_z = (lo, hi)
        fit.interval_parts = {
            "profile": [fit.cause.from_z(prof[0]), fit.cause.from_z(prof[1])],
            "jackknife_half_width_z": jk,
            "chain_half_width_z": chain,
            "residual_variance": s2_fit,
            "variance_floor": floor2,
            "scale": "log10" if fit.cause.log else "linear",
        }

    def domain_of(self, fit: CauseFit) -> tuple[float, float]:
        return fit.domain()
