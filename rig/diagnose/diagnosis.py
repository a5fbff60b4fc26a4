"""``diagnose(runs, params) -> Diagnosis``: which §6 extension explains a measured sweep.

Method (docs/diagnosis.md): compare with the baseline, build the signature
table, fit every cause by simulating the runs, validate by leaving one
frequency out, select with the validated error and an information criterion,
and apply the issue's practical threshold.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from rig.model.params import RigParams
from rig.diagnose.causes import catalogue
from rig.diagnose.fit import CauseFit, Fitter
from rig.diagnose.residuals import (
    CHAIN,
    N_COMPONENTS,
    TOL_AMPLITUDE,
    TOL_PHASE_DEG,
    MeasuredRun,
    check_runs,
    measured_runs,
)
from rig.diagnose.signatures import point_table, run_discrepancy, signature_table

# The practical threshold.
AGREE_AMPLITUDE_PCT = 100 * TOL_AMPLITUDE  # 0.5 %
AGREE_PHASE_DEG = TOL_PHASE_DEG  # 0.5 deg
MIN_REDUCTION = 0.30  # an extension must cut the validated error by at least 30 %
# Two causes whose validated errors are within this factor are "not told apart";
# the information criterion then decides and the report says so.
TIE_FACTOR = 1.10


@dataclass
class Diagnosis:
    cause: str
    parameters: dict[str, float]
    interval: dict[str, list[float]]
    baseline_error: dict
    extended_error: dict
    gain: dict
    candidates: list[dict]
    signatures: dict
    decision: dict
    summary: str
    parameter_info: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    # For the report (not in to_dict): per-run model harmonics.
    runs: list[MeasuredRun] = field(default_factory=list, repr=False)
    baseline_runs: list = field(default_factory=list, repr=False)
    extended_runs: list = field(default_factory=list, repr=False)

    def to_dict(self) -> dict:
        d = {
            "cause": self.cause,
            "parameters": self.parameters,
            "interval": self.interval,
            "parameter_info": self.parameter_info,
            "baseline_error": self.baseline_error,
            "extended_error": self.extended_error,
            "gain": self.gain,
            "candidates": self.candidates,
            "signatures": self.signatures,
            "decision": self.decision,
            "summary": self.summary,
            "timing": self.timing,
        }
        return _jsonable(d)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# --------------------------------------------------------------------------- errors and gain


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


def _reduction(before: float, after: float) -> float:
    if not (math.isfinite(before) and math.isfinite(after)) or before == 0:
        return math.nan
    return 100.0 * (1.0 - after / before)


def significant_reduction(reduction_pct: float) -> bool:
    """The issue's practical threshold: a cut of the validated error counts from MIN_REDUCTION on (nan never)."""
    return reduction_pct >= 100 * MIN_REDUCTION


# --------------------------------------------------------------------------- candidates


def _rms_R(R: np.ndarray) -> float:
    return float(np.sqrt(np.mean(R**2)))


def _ic(ss: float, n: int, k: int) -> tuple[float, float]:
    """AIC and BIC from the residual sum of squares (Gaussian likelihood), with the chain floor.

    The sum of squares is floored at n times the mean squared chain accuracy:
    below that, models cannot be told apart by this measurement chain.
    """
    floor = n * float(np.mean(CHAIN**2))
    s = max(ss, floor)
    ll = n * math.log(s / n)
    return ll + 2 * k, ll + k * math.log(n)


def _candidate_dict(fit: CauseFit, base_rms: float, n: int, aic0: float) -> dict:
    c = fit.cause
    ok = math.isfinite(fit.z_best)
    value = c.from_z(fit.z_best) if ok else math.nan
    lo, hi = (c.from_z(fit.interval_z[0]), c.from_z(fit.interval_z[1])) if ok and math.isfinite(fit.interval_z[0]) else (math.nan, math.nan)
    val_rms = _rms_R(fit.heldout_R) if fit.heldout_R is not None else math.nan
    fit_rms = math.sqrt(fit.ss_best / n) if ok else math.nan
    aic, bic = _ic(fit.ss_best, n, 1) if ok else (math.nan, math.nan)
    return {
        "cause": c.name,
        "parameter": c.field,
        "symbol": c.symbol,
        "unit": c.unit,
        "value": value,
        "interval": [lo, hi],
        "interval_at_search_bound": list(fit.at_bound),
        "search_range": [c.low, c.high],
        "null_value": c.null if math.isfinite(c.null) else "inf",
        "fitted_error": fit_rms,
        "validated_error": val_rms,
        "validated_reduction_pct": _reduction(base_rms, val_rms),
        "aic": aic,
        "bic": bic,
        "delta_aic_vs_baseline": aic - aic0 if ok else math.nan,
        "fold_values": {f"{f:g}": c.from_z(z) for f, z in fit.fold_z.items() if math.isfinite(z)},
        "model_runs": sum(len(p.harmonics) for p in fit.points),
        "failed_model_runs": fit.failures,
        "fit_stage": fit.stage,
        "interval_detail": fit.interval_parts,
    }


# --------------------------------------------------------------------------- diagnose


def diagnose(runs: Iterable[Any], params: RigParams | None = None, causes: Sequence[str] | None = None) -> Diagnosis:
    """Diagnose a measured sweep against the model with ``params`` (the baseline).

    ``runs``: the runs of a sweep (objects or dicts with frequency_hz,
    command_pct, valves, periods and record or harmonics). ``causes``
    restricts the catalogue (default: all of §6).
    """
    t_start = time.perf_counter()
    if params is None:
        from rig.model.params import load_params

        params = load_params()
    mruns = measured_runs(runs, params)
    check_runs(mruns)
    cat = catalogue(params)
    if causes is not None:
        unknown = set(causes) - {c.name for c in cat}
        if unknown:
            from rig.diagnose.residuals import DiagnosisInputError

            raise DiagnosisInputError(f"unknown cause(s) {', '.join(sorted(unknown))}; known: {', '.join(c.name for c in cat)}")
        cat = [c for c in cat if c.name in causes]
    t_prep = time.perf_counter() - t_start

    fitter = Fitter(mruns, params, cat)
    fitter.run()
    base = fitter.baseline
    n = len(mruns) * N_COMPONENTS
    base_rms = _rms_R(base.R)
    aic0, bic0 = _ic(base.ss, n, 0)

    cands = [_candidate_dict(fitter.fits[c.name], base_rms, n, aic0) for c in cat]
    order = sorted(range(len(cands)), key=lambda i: (math.inf if not math.isfinite(cands[i]["validated_error"]) else cands[i]["validated_error"]))

    # --- the decision (issue: method step 4) ---------------------------------
    base_disc = [run_discrepancy(r.harmonics, h) for r, h in zip(mruns, base.harmonics)]
    max_amp = _max_abs(d["amplitude_pct"] for d in base_disc)
    max_ph = _max_abs(d["phase_deg"] for d in base_disc)
    agrees = max_amp <= AGREE_AMPLITUDE_PCT and max_ph <= AGREE_PHASE_DEG
    best = cands[order[0]] if order else None
    tie_note = None
    winner = None
    if not agrees and best is not None and significant_reduction(best["validated_reduction_pct"]):
        winner = best
        if len(order) > 1:
            second = cands[order[1]]
            if second["validated_error"] <= TIE_FACTOR * best["validated_error"] and significant_reduction(second["validated_reduction_pct"]):
                # Not told apart by validation: the information criterion decides.
                if second["bic"] < best["bic"]:
                    winner = second
                other = best if winner is second else second
                tie_note = (f"{winner['cause']} and {other['cause']} have validated errors within "
                            f"{100 * (TIE_FACTOR - 1):.0f} % of each other; the lower BIC chose {winner['cause']}")
    if agrees:
        rule = (f"the baseline agrees within the measurement chain's accuracy (largest amplitude discrepancy "
                f"{max_amp:.2f} % <= {AGREE_AMPLITUDE_PCT:g} %, phase {max_ph:.2f}° <= {AGREE_PHASE_DEG:g}°)")
    elif winner is None:
        rule = (f"no extension cut the validated error by at least {100 * MIN_REDUCTION:.0f} % "
                f"(best: {best['cause']}, {best['validated_reduction_pct']:.1f} %)" if best else "no candidate could be fitted")
    else:
        rule = (f"{winner['cause']} cut the validated error by {winner['validated_reduction_pct']:.1f} % "
                f"(>= {100 * MIN_REDUCTION:.0f} %), the most of all causes")
    cause_name = winner["cause"] if winner else "none"

    # --- status and reasons of every candidate --------------------------------
    runner_up = next((cands[i] for i in order if winner is None or cands[i] is not winner), None)
    for i in order:
        c = cands[i]
        if winner is not None and c is winner:
            c["status"] = "selected"
            c["reason"] = rule
            continue
        reasons = []
        red = c["validated_reduction_pct"]
        if not math.isfinite(c["validated_error"]):
            reasons.append("could not be fitted (model runs failed across the range)")
        else:
            if winner is not None:
                ratio = c["validated_error"] / winner["validated_error"] if winner["validated_error"] > 0 else math.inf
                reasons.append(f"validated error {c['validated_error']:.3g} vs {winner['validated_error']:.3g} for {winner['cause']} "
                               f"({ratio:.2f}×)")
            else:
                reasons.append(f"validated error {c['validated_error']:.3g} vs baseline {base_rms:.3g}")
            if red < 100 * MIN_REDUCTION:
                reasons.append(f"reduction {red:.1f} % is below the {100 * MIN_REDUCTION:.0f} % threshold")
            if agrees:
                reasons.append("the baseline already agrees within the chain accuracy")
            if c["interval_at_search_bound"] and not agrees:
                reasons.append(f"fitted value at/near the search bound ({', '.join(c['interval_at_search_bound'])})")
            if winner is not None and c["bic"] > winner["bic"]:
                reasons.append(f"BIC higher by {c['bic'] - winner['bic']:.1f}")
        c["status"] = "runner-up" if (winner is not None and c is runner_up) else "rejected"
        c["reason"] = "; ".join(reasons)
    ranked = [cands[i] for i in order]
    for rank, c in enumerate(ranked, 1):
        c["rank"] = rank

    # --- errors and gain --------------------------------------------------------
    base_err = model_error(mruns, base.harmonics)
    base_err.update({"residual_rms": base_rms, "validated_residual_rms": base_rms, "aic": aic0, "bic": bic0})
    parameters: dict[str, float] = {}
    interval: dict[str, list[float]] = {}
    info: dict = {}
    extended_runs = list(base.harmonics)
    if winner is not None:
        fit = fitter.fits[winner["cause"]]
        fitter.ensure_full([winner["cause"]])
        extended_runs = list(fit.full.harmonics)
        ext_err = model_error(mruns, extended_runs)
        ext_err.update({"residual_rms": _rms_R(fit.full.R), "validated_residual_rms": winner["validated_error"],
                        "aic": winner["aic"], "bic": winner["bic"]})
        parameters = {winner["parameter"]: winner["value"]}
        interval = {winner["parameter"]: winner["interval"]}
        info = {winner["parameter"]: {"cause": winner["cause"], "symbol": winner["symbol"], "unit": winner["unit"],
                                      "confidence": 0.95, "at_search_bound": winner["interval_at_search_bound"]}}
    else:
        ext_err = dict(base_err)
    gain = {"error_reduction_pct": _reduction(base_rms, ext_err["validated_residual_rms"]),
            "fitted_error_reduction_pct": _reduction(base_rms, ext_err["residual_rms"])}
    for k in ("amplitude_pct", "phase_deg", "peak_bias_gain"):
        gain[k] = {"before_rms": base_err[f"{k}_rms"], "after_rms": ext_err[f"{k}_rms"],
                   "reduction_pct": _reduction(base_err[f"{k}_rms"], ext_err[f"{k}_rms"]),
                   "before_max": base_err[f"{k}_max"], "after_max": ext_err[f"{k}_max"]}
    gain["per_point"] = [
        {"frequency_hz": b["frequency_hz"], "command_pct": b["command_pct"],
         **{f"{k}_before": b[k] for k in ("amplitude_pct_single", "amplitude_pct_dual", "phase_deg_single", "phase_deg_dual", "peak_bias_gain_diff")},
         **{f"{k}_after": e[k] for k in ("amplitude_pct_single", "amplitude_pct_dual", "phase_deg_single", "phase_deg_dual", "peak_bias_gain_diff")}}
        for b, e in zip(base_err["per_point"], ext_err["per_point"])
    ]

    signatures = signature_table(mruns, base.harmonics)
    if winner is not None:
        after = signature_table(mruns, extended_runs)
        signatures["after_fit"] = {"by_frequency": after["by_frequency"], "by_command": after["by_command"],
                                   "by_mode": after["by_mode"], "description": after["description"]}

    decision = {
        "rule": rule,
        "baseline_within_accuracy": agrees,
        "baseline_max_amplitude_pct": max_amp,
        "baseline_max_phase_deg": max_ph,
        "agreement_threshold": {"amplitude_pct": AGREE_AMPLITUDE_PCT, "phase_deg": AGREE_PHASE_DEG},
        "min_validated_reduction_pct": 100 * MIN_REDUCTION,
        "validation": f"leave one frequency out ({len(fitter.freqs)} folds)",
        "information_criterion": "AIC and BIC from the residual sum of squares (floored at the chain accuracy)",
        "tie": tie_note,
        "residual_units": "one unit = 0.5 % amplitude, 0.5° phase, 0.5 % of the fundamental for harmonics 2-3",
    }
    total = time.perf_counter() - t_start
    timing = {
        "total_s": total,
        "preparation_s": t_prep,
        "stages_s": fitter.stage_s,
        "simulation_wall_s": fitter.sim.wall_s,
        "per_candidate_s": {c.name: fitter.sim.seconds.get(c.name, 0.0) for c in cat},
        "baseline_s": fitter.sim.seconds.get("baseline", 0.0),
        "model_runs": sum(fitter.sim.model_runs.values()),
        "batch_calls": fitter.sim.calls,
    }
    diag = Diagnosis(
        cause=cause_name, parameters=parameters, interval=interval, baseline_error=base_err,
        extended_error=ext_err, gain=gain, candidates=ranked, signatures=signatures, decision=decision,
        summary="", parameter_info=info, timing=timing, runs=mruns, baseline_runs=list(base.harmonics),
        extended_runs=extended_runs,
    )
    diag.summary = summary_paragraph(diag)
    return diag


def _fmt(v: float, unit: str) -> str:
    if unit == "-":
        return f"{v:.4g}"
    return f"{v:.3g} {unit}"


def summary_paragraph(d: Diagnosis) -> str:
    """One paragraph in plain words that names the cause."""
    be = d.baseline_error
    desc = "; ".join(d.signatures.get("description", []))
    head = (f"Against the baseline model, the measured runs differ by up to {be['amplitude_pct_max']:.2f} % in amplitude "
            f"and {be['phase_deg_max']:.2f}° in phase (RMS {be['amplitude_pct_rms']:.2f} %, {be['phase_deg_rms']:.2f}°), "
            f"and the peak bias gain by up to {be['peak_bias_gain_max']:.3f}. Signature: {desc}.")
    cands = d.candidates
    if d.cause == "none":
        best = cands[0] if cands else None
        why = d.decision["rule"]
        tail = f" The diagnosis is none: {why}."
        if best is not None and not d.decision["baseline_within_accuracy"]:
            tail += f" The closest cause, {best['cause']}, cut the validated error by only {best['validated_reduction_pct']:.1f} %."
        return head + tail
    w = next(c for c in cands if c["status"] == "selected")
    lo, hi = w["interval"]
    g = d.gain
    text = (f" The cause is {w['cause']} ({_cause_words(w['cause'])}): with {w['symbol']} = {_fmt(w['value'], w['unit'])} "
            f"(95 % interval {_fmt(lo, w['unit'])} to {_fmt(hi, w['unit'])}) the model cuts the validated "
            f"(leave-one-frequency-out) error by {g['error_reduction_pct']:.0f} %, the amplitude error from "
            f"{g['amplitude_pct']['before_rms']:.2f} % to {g['amplitude_pct']['after_rms']:.2f} % RMS, the phase error from "
            f"{g['phase_deg']['before_rms']:.2f}° to {g['phase_deg']['after_rms']:.2f}° and the peak bias gain error from "
            f"{g['peak_bias_gain']['before_rms']:.3f} to {g['peak_bias_gain']['after_rms']:.3f}.")
    others = [c for c in cands if c is not w][:2]
    if others:
        text += " Next best: " + "; ".join(
            f"{c['cause']} (validated reduction {c['validated_reduction_pct']:.0f} %)" for c in others) + "."
    if d.decision.get("tie"):
        text += f" Note: {d.decision['tie']}."
    return head + text


_WORDS = {
    "valve_dynamics": "the spools lag the command",
    "valve_mismatch": "valve 2 delivers a different flow than valve 1",
    "overlap": "the spools have a dead band around centre",
    "leakage": "oil leaks across the piston",
    "friction": "the piston sees Coulomb friction",
    "supply_droop": "the pump cannot hold the supply pressure",
    "junction_loss": "the tees lose pressure on the merged flow",
    "bulk_modulus": "the oil is softer or stiffer than nominal",
    "sensor_gain": "the accelerometer's calibration is off",
}


def _cause_words(name: str) -> str:
    return _WORDS.get(name, name)
