"""Which set of causes (up to 3) explains the runs: forward selection, backward elimination, swaps.

The FAMoS idea (Gabel et al. 2019): never try every subset. From the
baseline, add the cause that helps most, then try dropping each member and
swapping each member for another cause, and repeat until nothing passes the
rules (rules.py).

1. Screening: every cause on a grid of its primary parameter (the others at
   null), all runs, one batch. Each cause gets a validated error from the grid
   itself (for each held-out frequency the grid value that fits the others).
2. A step: for every cause not in the set, an additive surrogate (the set's
   residual plus that cause's screened change, with the set's parameters
   re-adjusted on their Jacobian) ranks the candidates; the best
   ``candidates_per_step`` are fitted jointly with the set by simulation (joint.py)
   and validated by leaving one frequency out.
3. A cause enters only if the rules accept it; after each entry every member
   must still earn its place (backward elimination), and each member is
   offered a swap for the best alternative cause.

Every joint fit tried is kept: explanations the data cannot tell apart from
the chosen one are reported as ambiguous.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from rig.diagnose import chain_bias, rules
from rig.diagnose.causes import Cause
from rig.diagnose.evaluate import Eval, Evaluator, Request, drive
from rig.diagnose.joint import JointFit, assignment, lm, lofo, profile

GRID_POINTS = 6
SURROGATE_FACTOR = 3.0  # candidates whose surrogate SS is within this factor of the best are fitted
KEEP_FACTOR = 25.0  # backward: removal leaves this x the sum of squares -> kept without a re-fit
DENSE = 121  # surrogate evaluation points across a cause's range
SCREEN_TOP = 2  # a forward step also fits the causes best on their own screened validated error
MAX_FITS_PER_STEP = 5  # at most this many fits in the first forward step
LOOKALIKES_PER_MEMBER = 2  # the final set: swaps fitted per member for their probabilities
LOOKALIKE_MISMATCH = 0.5  # a look-alike reproduces the member's own change of the residuals to within this share


def bic(fit_ss: float, n_obs: int, k: int) -> float:
    """BIC with unknown variance; the sum of squares is floored at the noise (n_obs noise units)."""
    s = max(fit_ss, n_obs)
    return n_obs * math.log(s / n_obs) + k * math.log(n_obs)


@dataclass
class Screen:
    cause: Cause
    z: np.ndarray  # grid of the primary parameter
    evals: list[Eval]
    val_w: float = math.nan  # validated RMS from the grid (noise units)
    best: int = -1

    def delta(self, base: Eval) -> list[tuple[float, np.ndarray]]:
        return [(float(z), ev.Rw - base.Rw) for z, ev in zip(self.z, self.evals) if ev.valid]


@dataclass
class SearchResult:
    baseline: JointFit
    final: JointFit
    tried: list[JointFit]
    screens: dict[str, Screen]
    steps: list[dict] = field(default_factory=list)
    stage_s: dict = field(default_factory=dict)


class Search:
    def __init__(self, evaluator: Evaluator, causes: Sequence[Cause], max_causes: int = 3, candidates_per_step: int = 3,
                 grid_points: int = GRID_POINTS):
        self.ev = evaluator
        self.causes = list(causes)
        self.max_causes = max_causes
        self.per_step = candidates_per_step
        self.grid_points = grid_points
        self.n = evaluator.n
        self.n_obs = self.n * 6
        self.freqs = [r.frequency_hz for r in evaluator.runs]
        freqs = sorted(set(self.freqs))
        self.fold_of = np.array([freqs.index(r.frequency_hz) for r in evaluator.runs])
        self.all_runs = list(range(self.n))
        self.tried: dict[tuple, JointFit] = {}
        self._biased: dict[tuple, chain_bias.BiasedFit | None] = {}
        self._light: dict[str, JointFit] = {}  # backward probes, by the member left out
        self.steps: list[dict] = []

    # ------------------------------------------------------------------ helpers
    def bic(self, fit: JointFit) -> float:
        return bic(fit.ss, self.n_obs, fit.k) if fit.ev is not None and fit.ev.valid else math.inf

    def _key(self, causes) -> tuple:
        return tuple(sorted(c.name for c in causes))

    def fit_sets(self, starts: list[tuple[tuple[Cause, ...], np.ndarray]]) -> list[JointFit]:
        """Fit (or recall) each set from its start, with held-out validation; all in lockstep."""
        new = [(cs, z) for cs, z in starts if self._key(cs) not in self.tried]
        seen = set()
        uniq = []
        for cs, z in new:
            if self._key(cs) not in seen:
                seen.add(self._key(cs))
                uniq.append((cs, z))
        fits = drive([lm(cs, z) for cs, z in uniq], self.ev)
        drive([lofo(f, self.fold_of, self.all_runs) for f in fits], self.ev)
        for f in fits:
            self.tried[self._key(f.causes)] = f
        return [self.tried[self._key(cs)] for cs, _ in starts]

    # ------------------------------------------------------------------ stages
    def run(self) -> SearchResult:
        t0 = time.perf_counter()
        (base_ev,) = self.ev.evaluate([Request({})])
        base = JointFit((), np.zeros(0), base_ev)
        base.heldout_Rw, base.heldout_R = base_ev.Rw.copy(), base_ev.R.copy()
        self.base = base
        stage = {"baseline": time.perf_counter() - t0}
        t0 = time.perf_counter()
        screens = self.screen(base_ev)
        stage["screening"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        current = base
        for _ in range(3 * self.max_causes):  # bounded: each pass adds, drops or swaps
            if len(current.causes) >= self.max_causes:
                break
            nxt = self.forward(current, screens)
            if nxt is None:
                break
            current = self.backward(nxt)
            current = self.swaps(current, screens)
        self.lookalikes(current, screens)
        stage["search"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if current.k:
            drive([profile(current, self.ev.W, self.freqs)], self.ev)
        stage["intervals"] = time.perf_counter() - t0
        # the rivals of the chosen set (`ambiguous`) come from the posterior over every set tried
        # (rig.diagnose.posterior), and their intervals are profiled there, only for those listed
        return SearchResult(base, current, list(self.tried.values()), screens, self.steps, stage)

    def screen(self, base_ev: Eval) -> dict[str, Screen]:
        reqs, meta = [], []
        for c in self.causes:
            q = c.primary
            lo, hi = q.z_bounds
            zs = [q.snap(float(z)) for z in np.linspace(lo, hi, self.grid_points)]
            nz = q.null_z()
            zs = sorted({round(z, 12) for z in zs if nz is None or abs(z - nz) > 1e-9})
            for z in zs:
                reqs.append(Request({q.field: q.from_z(z)}))
                meta.append((c.name, z))
        evs = self.ev.evaluate(reqs)
        grid: dict[str, list] = {c.name: [] for c in self.causes}
        for (name, z), ev in zip(meta, evs):
            grid[name].append((z, ev))
        out = {}
        for c in self.causes:
            pts = grid[c.name]
            nz = c.primary.null_z()
            if nz is not None:
                pts.append((nz, base_ev))
            pts.sort(key=lambda x: x[0])
            sc = Screen(c, np.array([z for z, _ in pts]), [e for _, e in pts])
            self._grid_validation(sc)
            out[c.name] = sc
        return out

    def _grid_validation(self, sc: Screen) -> None:
        valid = [i for i, e in enumerate(sc.evals) if e.valid]
        if not valid:
            return
        per_run = np.array([np.sum(sc.evals[i].Rw ** 2, axis=1) for i in valid])  # (G, n)
        sc.best = valid[int(np.argmin(per_run.sum(axis=1)))]
        held = np.zeros(self.n)
        for f in set(self.fold_of.tolist()):
            m = self.fold_of == f
            g = int(np.argmin(per_run[:, ~m].sum(axis=1)))
            held[m] = per_run[g, m]
        sc.val_w = float(np.sqrt(held.sum() / self.n_obs))

    def _dense(self, sc: Screen) -> tuple[np.ndarray, np.ndarray] | None:
        """(z on DENSE points, the cause's screened change of every residual there (Z, n*6)), or None."""
        pts = sc.delta(self.base.ev)
        if not pts:
            return None
        zs = np.array([z for z, _ in pts])
        D = np.stack([d.ravel() for _, d in pts])  # (G, n*6)
        if len(zs) >= 3:
            from scipy.interpolate import CubicSpline

            zg = np.linspace(zs[0], zs[-1], DENSE)
            return zg, CubicSpline(zs, D, axis=0)(zg)
        return zs, D

    def _surrogate(self, current: JointFit, sc: Screen) -> tuple[float, float]:
        """(approximate SS of current + this cause, start z of its primary).

        The cause's screened change of every residual is interpolated between the
        grid values (a cubic spline over z, DENSE points), added to the set's
        residual, and the set's parameters re-adjusted on their Jacobian."""
        dense = self._dense(sc)
        if dense is None:
            return (math.inf, sc.cause.primary.start_z())
        zg, Dg = dense
        r = current.ev.Rw.ravel()[None, :] + Dg  # (Z, n*6)
        J = current.J if current.k else None
        if J is not None and J.size:
            Q, _ = np.linalg.qr(J)
            r = r - (r @ Q) @ Q.T  # the set's parameters re-adjusted (linearised)
        ss = np.sum(r**2, axis=1)
        k = int(np.argmin(ss))
        return float(ss[k]), float(sc.cause.primary.clip(float(zg[k])))

    def forward(self, current: JointFit, screens: dict[str, Screen]) -> JointFit | None:
        names = {c.name for c in current.causes}
        ranked = []
        for c in self.causes:
            if c.name in names:
                continue
            ss, z = self._surrogate(current, screens[c.name])
            ranked.append((ss, c, z))
        ranked.sort(key=lambda x: x[0])
        if current.k and current.validated_w() <= rules.NOISE_FLOOR:
            d = rules.accept_addition(current.validated_w(), 0.0, self.bic(current), -math.inf)
            self.steps.append({"step": "add", "from": list(current.names), "tried": [], "best": None,
                               "accepted": False, "reason": d.reason})
            return None
        starts = []
        for _ss, c, z in self._to_fit(ranked, screens, first=current.k == 0):
            # Screening may save fits but must not change the answer: the first
            # ``per_step`` on the surrogate, the first ``SCREEN_TOP`` on their own screened validated
            # error (no linearisation: a payload mass, a sensor 5 % low that the surrogate ranks far
            # down), and every cause within SURROGATE_FACTOR of the best surrogate are fitted.
            z0 = np.concatenate([current.z, [z], [q.start_z() for q in c.params[1:]]])
            starts.append((current.causes + (c,), z0))
        if not starts:
            return None
        fits = self.fit_sets(starts)
        chain_like = []
        if current.k:  # a further cause must do more than a bias of the chain would
            kept = []
            for f in fits:
                cb = self._chain_like(f, current)
                if not cb.ok:
                    cb = self._beats_chain_bias(current, f)
                if cb.ok:
                    chain_like.append(f"{f.names[-1]}: {cb.reason}")
                else:
                    kept.append(f)
            fits = kept
            if not fits:
                self.steps.append({"step": "add", "from": list(current.names), "tried": [], "best": None,
                                   "accepted": False, "reason": "; ".join(chain_like)})
                return None
        best = min(fits, key=lambda f: f.validated_w())
        d = self._accept(current, best)
        self.steps.append({"step": "add", "from": list(current.names), "tried": [list(f.names) for f in fits],
                           "best": list(best.names), "accepted": d.ok,
                           "reason": d.reason + "".join(f"; not tried further: {w}" for w in chain_like)})
        return best if d.ok else None

    def _to_fit(self, ranked: list, screens: dict[str, Screen], first: bool = True) -> list:
        """The candidates a forward step fits (``ranked``: (surrogate SS, cause, start z), best first).
        The first step (from the baseline) also fits every cause within SURROGATE_FACTOR of the best
        surrogate and the first SCREEN_TOP on their own screened validated error, at most
        MAX_FITS_PER_STEP in all; a later step fits the first ``per_step`` on the surrogate."""
        ok = [r for r in ranked if math.isfinite(r[0])]
        if not ok:
            return []
        pick = {r[1].name for r in ok[: self.per_step]}
        if not first:  # later steps: the screening (against the baseline) says little; speed
            return [r for r in ok if r[1].name in pick]
        floor = max(ok[0][0], self.n_obs)
        base_w = self.base.validated_w()
        by_screen = sorted((r for r in ok if screens[r[1].name].val_w < base_w), key=lambda r: screens[r[1].name].val_w)
        near = [r for r in ok if max(r[0], self.n_obs) <= SURROGATE_FACTOR * floor]
        order = list(ok[: self.per_step]) + by_screen[:SCREEN_TOP] + near  # what a cut keeps first
        out, seen = [], set()
        for r in order:
            if r[1].name not in seen:
                seen.add(r[1].name)
                out.append(r)
        return out[: max(self.per_step, MAX_FITS_PER_STEP)]

    def _chain_like(self, with_cause: JointFit, without: JointFit) -> rules.Decision:
        """Whether the cause that ``with_cause`` adds to ``without`` changes the runs only as a chain bias would."""
        a, b = with_cause.ev, without.ev
        if a is None or b is None or not (a.valid and b.valid) or a.R.shape != b.R.shape:
            return rules.Decision(False, "not comparable")
        return rules.chain_bias_like(a.R - b.R, [self.ev.runs[i].frequency_hz for i in a.runs])

    def biased(self, fit: JointFit) -> chain_bias.BiasedFit | None:
        """``fit`` with the chain's bias (gain, delay) fitted as a nuisance (linearised, no simulation)."""
        key = self._key(fit.causes)
        if key not in self._biased:
            self._biased[key] = chain_bias.refit(fit, self.ev.W, self.fold_of, self.freqs)
        return self._biased[key]

    def _beats_chain_bias(self, without: JointFit, with_cause: JointFit) -> rules.Decision:
        """``ok`` means the cause that ``with_cause`` adds is NOT needed: the set without it plus a
        fitted chain bias does as well by the rules (with the bias fitted on both sides)."""
        a, b = self.biased(without), self.biased(with_cause)
        if a is None or b is None:
            return rules.Decision(False, "not comparable")
        d = rules.accept_addition(a.validated_w(), b.validated_w(), bic(a.ss, self.n_obs, a.k), bic(b.ss, self.n_obs, b.k))
        if d.ok:
            return rules.Decision(False, f"it beats a chain bias: with the bias fitted on both sides, {d.reason}")
        return rules.Decision(True, f"{'+'.join(without.names)} with {a.words()} does as well "
                                    f"(validated {a.validated_w():.3g} vs {b.validated_w():.3g} noise units, both with the bias): {d.reason}")

    def _accept(self, before: JointFit, after: JointFit) -> rules.Decision:
        if before.k == 0:
            return rules.accept_first(before.validated_w(), after.validated_w(), self.bic(before), self.bic(after))
        return rules.accept_addition(before.validated_w(), after.validated_w(), self.bic(before), self.bic(after))

    def probe_without(self, current: JointFit, members: Sequence[Cause]) -> dict[str, JointFit]:
        """For each member, the set without it, *not* fitted: the member at its null (the baseline's
        value), the others moved by one Gauss-Newton step on ``current``'s Jacobian, simulated
        exactly at both points (two batches for all members). The lower of the two is kept, with the
        linear prediction of the re-fit's sum of squares (``lin_ss``) and the others' Jacobian columns."""
        J = current.J
        assert J is not None and current.ev is not None
        pts = []
        for m in members:
            rest = tuple(c for c in current.causes if c is not m)
            cols = np.concatenate([np.arange(self._slice(current, c).start, self._slice(current, c).stop) for c in rest])
            pts.append((m, rest, cols, current.z[cols].copy()))
        starts = self.ev.evaluate([Request(assignment([q for c in rest for q in c.params], z)) for _, rest, _, z in pts])
        gn, lin = [], []
        for (_m, rest, cols, z), ev in zip(pts, starts):
            params = [q for c in rest for q in c.params]
            Jr = J[:, cols]
            r = ev.Rw.ravel() if ev.valid else np.full(Jr.shape[0], 1e3)
            dz = np.linalg.lstsq(Jr, -r, rcond=None)[0]
            zg = np.array([q.clip(float(v)) for q, v in zip(params, z + dz)])
            gn.append(zg)
            lin.append(float(np.sum((r + Jr @ (zg - z)) ** 2)))
        moved = self.ev.evaluate([Request(assignment([q for c in rest for q in c.params], zg)) for (_, rest, _, _), zg in zip(pts, gn)])
        out = {}
        for (m, rest, cols, z), ev0, zg, ev1, ss_lin in zip(pts, starts, gn, moved, lin):
            zz, ev = (zg, ev1) if ev1.ss <= ev0.ss else (z, ev0)
            out[m.name] = JointFit(rest, zz, ev, J[:, cols], lin_ss=ss_lin)
        return out

    def backward(self, current: JointFit) -> JointFit:
        while current.k and len(current.causes) >= 2:
            # A member whose removal leaves KEEP_FACTOR x the set's sum of squares even after the
            # others are re-adjusted (the linear prediction and the simulated Gauss-Newton point
            # both) is kept without a joint re-fit of the set without it: the rules need 1.25x.
            untried = [m for m in current.causes if self._key(c for c in current.causes if c is not m) not in self.tried]
            probes = self.probe_without(current, untried) if untried and current.J is not None else {}
            floor = KEEP_FACTOR * max(current.ss, self.n_obs)
            clear = {n for n, p in probes.items() if min(p.lin_ss, p.ss) >= floor}
            self._light.update(probes)
            if clear:
                self.steps.append({"step": "keep", "from": list(current.names), "kept": sorted(clear),
                                   "reason": f"without it the others re-adjusted leave >= {KEEP_FACTOR:g}x the sum of squares "
                                             "(one Gauss-Newton step, simulated); the rules need 1.25x: kept without a re-fit"})
            starts = []
            for m in current.causes:
                if m.name in clear:
                    continue
                rest = tuple(c for c in current.causes if c is not m)
                z0 = np.concatenate([current.z[self._slice(current, c)] for c in rest])
                starts.append((rest, z0))
            reduced = iter(self.fit_sets(starts))
            drops = []
            for m in current.causes:
                if m.name in clear:
                    continue
                red = next(reduced)
                d = self._accept(red, current) if red.k else rules.accept_first(
                    self.base.validated_w(), current.validated_w(), self.bic(self.base), self.bic(current))
                if d.ok and red.k:
                    cb = self._chain_like(current, red)
                    if not cb.ok:
                        cb = self._beats_chain_bias(red, current)
                    if cb.ok:
                        d = rules.Decision(False, cb.reason)
                if not d.ok:
                    drops.append((red.validated_w(), m, red, d))
            if not drops:
                return current
            _, m, red, d = min(drops, key=lambda x: x[0])
            self.steps.append({"step": "drop", "from": list(current.names), "dropped": m.name, "reason": d.reason})
            current = red
        return current

    def swaps(self, current: JointFit, screens: dict[str, Screen]) -> JointFit:
        if current.k == 0:
            return current
        names = {c.name for c in current.causes}
        starts = []
        for m in current.causes:
            rest, rest_fit = self._rest_fit(current, m)
            if rest_fit is None:
                continue
            ranked = sorted(((self._surrogate(rest_fit, screens[c.name]), c) for c in self.causes if c.name not in names),
                            key=lambda x: x[0][0])
            for (ss, z), c in ranked[:1]:
                # a swap the surrogate puts far above the set itself cannot win by 10 %: not fitted
                if math.isfinite(ss) and ss <= SURROGATE_FACTOR * max(current.ss, self.n_obs):
                    z0 = np.concatenate([rest_fit.z, [z], [q.start_z() for q in c.params[1:]]])
                    starts.append((rest + (c,), z0))
        if not starts:
            return current
        fits = self.fit_sets(starts)
        best = min(fits, key=lambda f: f.validated_w())
        if best.validated_w() < current.validated_w() / (1 + rules.MIN_STEP_REDUCTION / 2) and self.bic(best) < self.bic(current):
            self.steps.append({"step": "swap", "from": list(current.names), "to": list(best.names),
                               "reason": f"validated error {current.validated_w():.3g} -> {best.validated_w():.3g}"})
            return best
        return current

    def _rest_fit(self, current: JointFit, m: Cause) -> tuple[tuple[Cause, ...], JointFit | None]:
        """(the set without ``m``, its fit): fitted, or the probe of a member kept in backward without a
        re-fit (one Gauss-Newton step), or None when neither is at hand."""
        rest = tuple(c for c in current.causes if c is not m)
        rest_fit = self.tried.get(self._key(rest)) if rest else self.base
        if rest_fit is None:
            light = self._light.get(m.name)
            rest_fit = light if light is not None and self._key(light.causes) == self._key(rest) else None
        return rest, rest_fit

    def lookalikes(self, current: JointFit, screens: dict[str, Screen]) -> None:
        """Fit the final set with each member swapped for its look-alikes: the causes whose screened change
        of the residuals (against the baseline) reproduces the member's own at its fitted value to within
        LOOKALIKE_MISMATCH of its size, the closest LOOKALIKES_PER_MEMBER a member.

        A look-alike (a sensor 5 % low for a supply 10 % low) explains what the member explains about
        as well; a swap wins only by 10 %, so the swaps step need not fit it, but without a fit it has
        no probability and the answer would read as unique. The chosen set is not
        changed here; posterior.py weighs every fitted set."""
        if current.k == 0:
            return
        names = {c.name for c in current.causes}
        starts = []
        for m in current.causes:
            own = self._dense(screens[m.name])
            if own is None:
                continue
            zm = float(current.z[self._slice(current, m)][0])
            target = own[1][int(np.argmin(np.abs(own[0] - zm)))]  # m's own change of the residuals at its fitted value
            size = float(np.linalg.norm(target))
            if not size > 0:
                continue
            rest = tuple(c for c in current.causes if c is not m)
            z_rest = np.concatenate([current.z[self._slice(current, c)] for c in rest]) if rest else np.zeros(0)
            alike = []
            for c in self.causes:
                dense = None if c.name in names else self._dense(screens[c.name])
                if dense is None:
                    continue
                miss = np.linalg.norm(dense[1] - target[None, :], axis=1)
                i = int(np.argmin(miss))
                if miss[i] <= LOOKALIKE_MISMATCH * size:
                    alike.append((float(miss[i]), c, float(c.primary.clip(float(dense[0][i])))))
            for _miss, c, z in sorted(alike, key=lambda x: x[0])[:LOOKALIKES_PER_MEMBER]:
                z0 = np.concatenate([z_rest, [z], [q.start_z() for q in c.params[1:]]])
                starts.append((rest + (c,), z0))
        new = [cs for cs, _ in starts if self._key(cs) not in self.tried]
        if new:
            self.fit_sets(starts)
            self.steps.append({"step": "look-alikes", "from": list(current.names),
                               "tried": [sorted(c.name for c in cs) for cs in new], "accepted": False,
                               "reason": "fitted for their probabilities; the chosen set is not changed here"})

    def _slice(self, fit: JointFit, cause: Cause) -> slice:
        i = 0
        for c in fit.causes:
            if c is cause:
                return slice(i, i + len(c.params))
            i += len(c.params)
        raise KeyError(cause.name)

