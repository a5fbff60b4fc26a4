"""Errors of a model against measured runs, in plain units, and the accuracy checks of the verdict."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rig.model.metrics import Harmonics
from rig.diagnose import rules
from rig.diagnose.residuals import MeasuredRun, shape
from rig.diagnose.signatures import point_table, run_discrepancy


def _rms(xs) -> float:
    a = np.array([x for x in xs if math.isfinite(x)])
    return float(np.sqrt(np.mean(a**2))) if a.size else math.nan


def _max_abs(xs) -> float:
    a = np.array([x for x in xs if math.isfinite(x)])
    return float(np.max(np.abs(a))) if a.size else math.nan


def model_error(runs: Sequence[MeasuredRun], model: Sequence) -> dict:
    """Errors of a model against the measured runs: per run, per point and overall."""
    per_run = [{"frequency_hz": r.frequency_hz, "command_pct": r.command_pct, "valves": r.mode,
                **run_discrepancy(r.harmonics, h)} for r, h in zip(runs, model)]
    points = point_table(runs, model)
    by_point = []
    for p in points:
        f, c = p["frequency_hz"], p["command_pct"]
        rr = {x["valves"]: x for x in per_run if x["frequency_hz"] == f and x["command_pct"] == c}
        by_point.append({"frequency_hz": f, "command_pct": c,
                         "amplitude_pct_single": rr["single"]["amplitude_pct"], "amplitude_pct_dual": rr["dual"]["amplitude_pct"],
                         "phase_deg_single": rr["single"]["phase_deg"], "phase_deg_dual": rr["dual"]["phase_deg"],
                         "peak_bias_gain_diff": p["peak_bias_gain_diff"]})
    amp = [x["amplitude_pct"] for x in per_run]
    ph = [x["phase_deg"] for x in per_run]
    pbg = [p["peak_bias_gain_diff"] for p in points]
    return {
        "amplitude_pct_rms": _rms(amp), "amplitude_pct_max": _max_abs(amp),
        "phase_deg_rms": _rms(ph), "phase_deg_max": _max_abs(ph),
        "peak_bias_gain_rms": _rms(pbg), "peak_bias_gain_max": _max_abs(pbg),
        "per_point": by_point,
    }


def within_accuracy(runs: Sequence[MeasuredRun], model: Sequence) -> bool:
    """Every run within the chain's accuracy in amplitude and phase of harmonic 1."""
    for r, h in zip(runs, model):
        d = run_discrepancy(r.harmonics, h)
        if not (abs(d["amplitude_pct"]) <= rules.ACCURACY_AMPLITUDE_PCT and abs(d["phase_deg"]) <= rules.ACCURACY_PHASE_DEG):
            return False
    return True


def _distortion_pct(m: Harmonics, s) -> tuple[float, float]:
    if not isinstance(s, Harmonics):
        return math.nan, math.nan
    return 100 * abs(shape(m, 2) - shape(s, 2)), 100 * abs(shape(m, 3) - shape(s, 3))


def worsened_metrics(runs: Sequence[MeasuredRun], baseline: Sequence, extended: Sequence) -> list[str]:
    """Metrics the extended model makes worse beyond accuracy where the baseline was within it."""
    out = []
    for r, b, e in zip(runs, baseline, extended):
        db, de = run_discrepancy(r.harmonics, b), run_discrepancy(r.harmonics, e)
        where = f"{r.frequency_hz:g} Hz/{r.command_pct:g} % {r.mode}"
        for key, acc, unit in (("amplitude_pct", rules.ACCURACY_AMPLITUDE_PCT, "%"), ("phase_deg", rules.ACCURACY_PHASE_DEG, "°")):
            if rules.worse_beyond_accuracy(db[key], de[key], acc):
                out.append(f"{key.split('_')[0]} at {where} ({db[key]:+.2f} {unit} -> {de[key]:+.2f} {unit})")
        for k, (xb, xe) in zip((2, 3), zip(_distortion_pct(r.harmonics, b), _distortion_pct(r.harmonics, e))):
            if rules.worse_beyond_accuracy(xb, xe, rules.ACCURACY_DISTORTION_PCT):
                out.append(f"harmonic {k} at {where} ({xb:.2f} -> {xe:.2f} % of the fundamental)")
    pb, pe = point_table(runs, baseline), point_table(runs, extended)
    for a, b in zip(pb, pe):
        if rules.worse_beyond_accuracy(a["peak_bias_gain_diff"], b["peak_bias_gain_diff"], rules.ACCURACY_PEAK_BIAS_GAIN):
            out.append(f"peak bias gain at {a['frequency_hz']:g} Hz/{a['command_pct']:g} % "
                       f"({a['peak_bias_gain_diff']:+.3f} -> {b['peak_bias_gain_diff']:+.3f})")
    return out
