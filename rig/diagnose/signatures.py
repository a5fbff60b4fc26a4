"""The discrepancy between measured runs and a model, against frequency, command and valve mode."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rig.errors import MetricsError
from rig.model.metrics import Harmonics, point_metrics
from rig.diagnose.residuals import TOL_AMPLITUDE, TOL_PHASE_DEG, MeasuredRun, thd


def run_discrepancy(m: Harmonics, s: Harmonics | Exception | None) -> dict:
    """Amplitude ratio (%), phase difference (deg) of harmonic 1 and THD change (percentage points)."""
    if s is None or isinstance(s, Exception) or abs(s.coeffs[0]) == 0:
        return {"amplitude_pct": math.nan, "phase_deg": math.nan, "thd_change_pct": math.nan}
    ratio = m.coeffs[0] / s.coeffs[0]
    return {
        "amplitude_pct": 100.0 * (abs(ratio) - 1.0),
        "phase_deg": math.degrees(math.atan2(ratio.imag, ratio.real)),
        "thd_change_pct": 100.0 * (thd(m) - thd(s)),
    }


def peak_bias_gain(single: Harmonics, dual: Harmonics) -> float:
    try:
        return point_metrics(single, dual).peak_bias_gain
    except (MetricsError, AttributeError):
        return math.nan


def point_table(runs: Sequence[MeasuredRun], model: Sequence) -> list[dict]:
    """Per point: measured and model peak bias gain and their difference."""
    idx = {(r.frequency_hz, r.command_pct, r.mode): i for i, r in enumerate(runs)}
    out = []
    for f, c in sorted({r.point for r in runs}):
        if (f, c, "single") not in idx or (f, c, "dual") not in idx:
            continue  # a point whose other run is an outlier
        i_s, i_d = idx[(f, c, "single")], idx[(f, c, "dual")]
        pm = peak_bias_gain(runs[i_s].harmonics, runs[i_d].harmonics)
        ms, md = model[i_s], model[i_d]
        ok = isinstance(ms, Harmonics) and isinstance(md, Harmonics)
        pb = peak_bias_gain(ms, md) if ok else math.nan
        out.append({"frequency_hz": f, "command_pct": c, "peak_bias_gain_measured": pm,
                    "peak_bias_gain_model": pb, "peak_bias_gain_diff": pm - pb})
    return out


def _mean(xs) -> float:
    xs = [x for x in xs if math.isfinite(x)]
    return float(np.mean(xs)) if xs else math.nan


def signature_table(runs: Sequence[MeasuredRun], model: Sequence) -> dict:
    """The signature table: per run, per point, and the means by frequency, command and mode."""
    rows = []
    for r, h in zip(runs, model):
        rows.append({"frequency_hz": r.frequency_hz, "command_pct": r.command_pct, "valves": r.mode,
                     **run_discrepancy(r.harmonics, h)})
    points = point_table(runs, model)
    freqs = sorted({r["frequency_hz"] for r in rows})
    cmds = sorted({r["command_pct"] for r in rows})
    modes = [m for m in ("single", "dual") if any(r["valves"] == m for r in rows)]
    keys = ("amplitude_pct", "phase_deg", "thd_change_pct")

    def agg(sel) -> dict:
        sub = [r for r in rows if sel(r)]
        return {k: _mean(r[k] for r in sub) for k in keys}

    by_frequency = {m: [{"frequency_hz": f, **agg(lambda r, f=f, m=m: r["frequency_hz"] == f and r["valves"] == m)} for f in freqs] for m in modes}
    by_command = {m: [{"command_pct": c, **agg(lambda r, c=c, m=m: r["command_pct"] == c and r["valves"] == m)} for c in cmds] for m in modes}
    by_mode = [{"valves": m, **agg(lambda r, m=m: r["valves"] == m)} for m in modes]
    pbg_by_f = [{"frequency_hz": f, "peak_bias_gain_diff": _mean(p["peak_bias_gain_diff"] for p in points if p["frequency_hz"] == f)} for f in freqs]
    pbg_by_c = [{"command_pct": c, "peak_bias_gain_diff": _mean(p["peak_bias_gain_diff"] for p in points if p["command_pct"] == c)} for c in cmds]
    return {
        "runs": rows,
        "points": points,
        "by_frequency": by_frequency,
        "by_command": by_command,
        "by_mode": by_mode,
        "peak_bias_gain_by_frequency": pbg_by_f,
        "peak_bias_gain_by_command": pbg_by_c,
        "description": describe(rows),
    }


def describe(rows: list[dict]) -> list[str]:
    """Plain-words statements about how the discrepancy depends on frequency, command and mode.

    A dependence is stated when the spread of the means across that variable
    exceeds one tolerance (0.5 % amplitude, 0.5 deg phase).
    """
    out = []
    for key, tol, what, unit in (("amplitude_pct", 100 * TOL_AMPLITUDE, "amplitude", "%"), ("phase_deg", TOL_PHASE_DEG, "phase", "°")):
        vals = [r[key] for r in rows if math.isfinite(r[key])]
        if not vals:
            continue
        worst = max(vals, key=abs)
        if abs(worst) <= tol:
            out.append(f"{what}: within ±{tol:g} {unit} everywhere (largest {worst:+.2f} {unit})")
            continue
        parts = []
        modes = {}
        for m in ("single", "dual"):
            mv = [r[key] for r in rows if r["valves"] == m and math.isfinite(r[key])]
            if mv:
                modes[m] = float(np.mean(mv))
        if len(modes) == 2:
            ms, md = modes["single"], modes["dual"]
            if abs(ms) <= tol / 2 and abs(md) > tol:
                parts.append("in dual runs only")
            elif abs(md - ms) > tol:
                parts.append(f"larger in {'dual' if abs(md) > abs(ms) else 'single'} runs (mean {ms:+.2f} {unit} single, {md:+.2f} {unit} dual)")
            else:
                parts.append("alike in both modes")
        for var, name in (("frequency_hz", "frequency"), ("command_pct", "command")):
            levels = sorted({r[var] for r in rows})
            means = [float(np.mean([r[key] for r in rows if r[var] == v and math.isfinite(r[key])])) for v in levels]
            spread = max(means) - min(means)
            if spread <= tol:
                parts.append(f"about constant across {name}")
                continue
            mags = [abs(x) for x in means]
            k = int(np.argmax(mags))
            trend = "grows with" if k == len(levels) - 1 else "is largest at small" if k == 0 else "peaks at mid"
            lvl = f"{levels[k]:g} {'Hz' if var == 'frequency_hz' else '%'}"
            parts.append(f"{trend} {name} (mean {means[k]:+.2f} {unit} at {lvl})")
        out.append(f"{what}: up to {worst:+.2f} {unit}; " + ", ".join(parts))
    return out
