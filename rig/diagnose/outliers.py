"""Runs that disagree with their neighbours in a way no cause explains (issue 16, item 3).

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
