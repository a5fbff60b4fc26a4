"""Runs that disagree with their neighbours in a way no cause explains.

Two steps, so that a single bad run is never bent into a cause and a real
effect is never thrown away as a bad run:

1. ``suspects``: against the baseline, each run's discrepancy (amplitude %,
   phase °) is compared with a least-squares curve in frequency through the
   other runs of its line (same valves, same command). A run is a suspect
   when it misses that curve by more than ``JUMP_PCT`` % / ``JUMP_DEG`` ° (times
   ``END_FACTOR`` at the first and last frequency, where the curve
   extrapolates) and by more than ``ROBUST_FACTOR`` times the scatter of the
   others about their curve: the neighbours agree with each other, the run
   does not. At most ``MAX_FRACTION`` of the runs (one at least) can be
   suspects: more is a pattern, not bad runs.
2. ``confirm``: the suspects are left out of the fit; then the fitted model is
   run for them. A suspect that the fitted model predicts within
   ``EXPLAINED_PCT`` % / ``EXPLAINED_DEG`` ° (or within 3x the typical miss of the
   fitted runs) is explained after all and goes back in; the others are the
   outliers, each with the reason in words.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rig.diagnose.residuals import MeasuredRun
from rig.diagnose.signatures import run_discrepancy

JUMP_PCT = 1.5
JUMP_DEG = 1.5
END_FACTOR = 1.5  # the threshold at the first and last frequency (extrapolated)
ROBUST_FACTOR = 4.0
MAX_FRACTION = 0.1
EXPLAINED_PCT = 1.0
EXPLAINED_DEG = 1.0


def _disc(runs: Sequence[MeasuredRun], model: Sequence) -> list[dict]:
    return [run_discrepancy(r.harmonics, h) for r, h in zip(runs, model)]


def neighbour_misses(runs: Sequence[MeasuredRun], model: Sequence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(miss (n, 2), spread (n, 2), at_end (n,)): each run's discrepancy (amplitude %, phase °)
    against a least-squares curve in frequency through the other runs of its line (same valves
    and command: a straight line through 2-3 others, a parabola through 4 or more), and the RMS
    scatter of those others about the curve (how consistent the neighbours are)."""
    d = _disc(runs, model)
    n = len(runs)
    miss = np.zeros((n, 2))
    spread = np.zeros((n, 2))
    at_end = np.zeros(n, dtype=bool)
    lines: dict[tuple, list[int]] = {}
    for i, r in enumerate(runs):
        lines.setdefault((r.mode, r.command_pct), []).append(i)
    for idx in lines.values():
        idx = sorted(idx, key=lambda i: runs[i].frequency_hz)
        if len(idx) < 3:
            continue
        f = np.array([runs[i].frequency_hz for i in idx])
        vals = np.array([[d[i]["amplitude_pct"], d[i]["phase_deg"]] for i in idx])
        if not np.all(np.isfinite(vals)):
            continue
        for a, i in enumerate(idx):
            others = [b for b in range(len(idx)) if b != a]
            deg = 2 if len(others) >= 4 else 1
            x = f[others] / f.max()
            for comp in (0, 1):
                coef = np.polyfit(x, vals[others, comp], deg)
                pred = np.polyval(coef, f[a] / f.max())
                miss[i, comp] = vals[a, comp] - pred
                res = vals[others, comp] - np.polyval(coef, x)
                dof = max(len(others) - deg - 1, 1)
                spread[i, comp] = float(np.sqrt(np.sum(res**2) / dof))
            at_end[i] = a in (0, len(idx) - 1)
    return miss, spread, at_end


def suspects(runs: Sequence[MeasuredRun], baseline: Sequence) -> list[int]:
    miss, spread, at_end = neighbour_misses(runs, baseline)
    thr = np.array([JUMP_PCT, JUMP_DEG])[None, :] * np.where(at_end, END_FACTOR, 1.0)[:, None]
    thr = np.maximum(thr, ROBUST_FACTOR * spread)
    score = np.max(np.abs(miss) / thr, axis=1)
    cand = [i for i in np.argsort(-score) if score[i] > 1.0]
    cap = max(1, int(MAX_FRACTION * len(runs)))
    return sorted(int(i) for i in cand[:cap])


def confirm(runs: Sequence[MeasuredRun], model: Sequence, fitted: Sequence[int], suspect: Sequence[int]) -> tuple[list[int], dict[int, str]]:
    """(outliers, reasons): suspects the fitted model does not explain."""
    d = _disc(runs, model)
    fit_amp = [abs(d[i]["amplitude_pct"]) for i in fitted if math.isfinite(d[i]["amplitude_pct"])]
    fit_ph = [abs(d[i]["phase_deg"]) for i in fitted if math.isfinite(d[i]["phase_deg"])]
    typ_amp = float(np.median(fit_amp)) if fit_amp else 0.0
    typ_ph = float(np.median(fit_ph)) if fit_ph else 0.0
    lim_amp = max(EXPLAINED_PCT, 3 * typ_amp)
    lim_ph = max(EXPLAINED_DEG, 3 * typ_ph)
    out, why = [], {}
    for i in suspect:
        a, p = d[i]["amplitude_pct"], d[i]["phase_deg"]
        if math.isfinite(a) and math.isfinite(p) and abs(a) <= lim_amp and abs(p) <= lim_ph:
            continue
        out.append(i)
        r = runs[i]
        why[i] = (f"reads {a:+.2f} % / {p:+.2f}° against the fitted model, while the other runs of this sweep "
                  f"miss it by a typical {typ_amp:.2f} % / {typ_ph:.2f}°; its neighbours at "
                  f"{r.command_pct:g} % ({r.mode}) do not show this, so no cause explains it (a bad run: sensor "
                  f"mounting, cable, trigger); it is left out of the fit")
    return out, why


# The outlier step before the veto: a fit that explains the sweep is not thrown
# away because one run reads worse. Before "worse beyond the chain's accuracy somewhere" applies,
# the runs that cannot speak for the chain's accuracy are set aside, each with its reason:
# a run whose own measurement is not good to that accuracy (2 sigma of its noise, hum on a
# harmonic included: noise.with_hum), and a run that misses the fitted model by far more than
# the others do (``FIT_OUTLIER_FACTOR`` x their median and ``FIT_OUTLIER_Z`` robust deviations
# above it). At most ``MAX_FRACTION`` of the runs (one at least): more is a pattern.
FIT_OUTLIER_FACTOR = 3.0
NOISY_MAX_FRACTION = 1 / 3  # more runs too noisy for the accuracy than this: the checks keep them all


def _own_noise_reason(r: MeasuredRun) -> str | None:
    """Why the run's own measurement is not good to the chain's accuracy (2 sigma of its noise, hum on a
    harmonic included, beyond 0.5 % or 0.5 degrees), or None when it is (or its noise is unknown)."""
    from rig.diagnose import rules

    if r.noise is None:
        return None
    amp, ph = 200 * float(r.noise[0]), math.degrees(2 * float(r.noise[1]))
    if amp > rules.ACCURACY_AMPLITUDE_PCT or ph > rules.ACCURACY_PHASE_DEG:
        return (f"its own measurement is not good to the chain's accuracy (2 sigma of its noise: {amp:.2f} % / {ph:.2f}°"
                + (": " + "; ".join(r.notes) if r.notes else "") + ")")
    return None


def noisy_runs(runs: Sequence[MeasuredRun]) -> dict[int, str]:
    """{run index: why}: runs whose own measurement is not good to the chain's accuracy (2 sigma of
    their noise, hum on a harmonic included, beyond 0.5 % or 0.5 degrees). The accuracy checks of the
    verdict (baseline within accuracy, every run within it after the fit, nothing made worse) do not
    rest on them; the fit keeps them at their (low) weight. When more than a third of the runs are
    that noisy, none is left out: the checks must rest on most of the sweep."""
    out = _too_noisy(runs)
    return out if len(out) <= NOISY_MAX_FRACTION * len(runs) else {}


def _too_noisy(runs: Sequence[MeasuredRun]) -> dict[int, str]:
    return {i: why for i, r in enumerate(runs) if (why := _own_noise_reason(r)) is not None}


FIT_OUTLIER_Z = 5.0


def veto_exempt(runs: Sequence[MeasuredRun], rw: np.ndarray) -> dict[int, str]:
    """{run index: why its metrics cannot veto the fit}; ``rw`` (n, 6): the fit's noise-weighted residual."""
    out = _too_noisy(runs)
    per = np.sqrt(np.mean(np.asarray(rw, dtype=float) ** 2, axis=1))
    med = float(np.median(per))
    mad = 1.4826 * float(np.median(np.abs(per - med)))
    thr = max(FIT_OUTLIER_FACTOR * med, med + FIT_OUTLIER_Z * mad)
    cand = [int(i) for i in np.argsort(-per) if per[i] > thr and int(i) not in out]
    cap = max(1, int(MAX_FRACTION * len(runs)))
    for i in cand[: max(0, cap - len(out))]:
        r = runs[i]
        out[i] = (f"it misses the fitted model by {per[i]:.3g} noise units where the other runs miss it by a typical "
                  f"{med:.3g}" + ("; " + "; ".join(r.notes) if r.notes else ""))
    return dict(sorted(out.items())[:cap]) if len(out) > cap else out


def vetoing_outliers(runs: Sequence[MeasuredRun], baseline: Sequence, extended: Sequence, rw: np.ndarray) -> dict[int, str]:
    """{run index: reason}: the exempt runs (``veto_exempt``) on whose points the fit's veto rests, when the
    fit makes nothing worse on the other runs; else {} (the veto stands)."""
    from rig.diagnose.errors import worsened_metrics

    exempt = veto_exempt(runs, rw)
    if not exempt:
        return {}
    pts = {runs[i].point for i in exempt}
    keep = [j for j, r in enumerate(runs) if r.point not in pts]
    if worsened_metrics([runs[j] for j in keep], [baseline[j] for j in keep], [extended[j] for j in keep]):
        return {}
    out = {}
    for i, why in exempt.items():
        pair = [j for j, r in enumerate(runs) if r.point == runs[i].point]
        w = worsened_metrics([runs[j] for j in pair], [baseline[j] for j in pair], [extended[j] for j in pair])
        if w:
            out[i] = (f"the fit makes {'; '.join(w)} worse here and nowhere else, but {why}; this run cannot veto a fit "
                      "the other runs support: it is left out of the fit and of the veto")
    return out
