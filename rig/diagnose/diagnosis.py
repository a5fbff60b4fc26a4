"""``diagnose(runs, params) -> Diagnosis``: which causes explain a measured sweep, and how well.

Method (docs/diagnosis.md): compare every run with the baseline; set aside
runs that disagree with their neighbours (outliers.py); search sets of up to
three causes fitted jointly by simulation (search.py); check the fit after
the fit (residual against the chain's floor, no metric made worse); put the
suspects back that the fitted model explains; state the verdict (rules.py),
what is still unexplained, the explanations the data cannot tell apart and
where to measure next (experiment.py).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from rig.model.executor import DaskExecutor, Executor
from rig.model.params import RigParams
from rig.diagnose import chain_bias, rules
from rig.diagnose.causes import catalogue
from rig.diagnose.errors import model_error, worsened_metrics, within_accuracy
from rig.diagnose.evaluate import Evaluator, Request, drive
from rig.diagnose.executor import using
from rig.diagnose.joint import JointFit, lm, lofo, profile
from rig.diagnose.noise import weights
from rig.diagnose.outliers import confirm, suspects
from rig.diagnose.residuals import CHAIN, TOLERANCE, MeasuredRun, check_runs, measured_runs
from rig.protocol.errors import DiagnosisInputError
from rig.diagnose.search import Search, bic
from rig.diagnose.signatures import describe, run_discrepancy, signature_table
from rig.diagnose.words import candidates_table, cause_entry, summary_paragraph, unexplained_words

MIN_REDUCTION = rules.MIN_REDUCTION  # kept importable here for old callers


@dataclass
class Diagnosis:
    verdict: str
    causes: list[dict]
    ambiguous: list[dict]
    outliers: list[dict]
    next_experiment: list[dict]
    baseline_error: dict
    extended_error: dict
    gain: dict
    candidates: list[dict]
    signatures: dict
    decision: dict
    unexplained: dict
    summary: str = ""
    search: list[dict] = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    next_reading: list[dict] = field(default_factory=list)  # instrument readings that separate the leading sets
    posterior: dict = field(default_factory=dict)  # the visited sets with their probabilities (posterior.py)
    # For the report (not in to_dict): per-run model harmonics, all runs.
    runs: list[MeasuredRun] = field(default_factory=list, repr=False)
    baseline_runs: list = field(default_factory=list, repr=False)
    extended_runs: list = field(default_factory=list, repr=False)
    outlier_index: list = field(default_factory=list, repr=False)

    @property
    def cause(self) -> str:
        return self.causes[0]["cause"] if self.causes else "none"

    @property
    def parameters(self) -> dict[str, float]:
        return {k: v for c in self.causes for k, v in c["parameters"].items()}

    @property
    def interval(self) -> dict[str, list[float]]:
        return {k: v for c in self.causes for k, v in c["interval"].items()}

    @property
    def parameter_info(self) -> dict:
        return {k: {"cause": c["cause"], **c["parameter_info"][k]} for c in self.causes for k in c["parameters"]}

    def to_dict(self) -> dict:
        d = {
            "verdict": self.verdict,
            "cause": self.cause,
            "causes": self.causes,
            "ambiguous": self.ambiguous,
            "outliers": self.outliers,
            "next_experiment": self.next_experiment,
            "next_reading": self.next_reading,
            "posterior": self.posterior,
            "parameters": self.parameters,
            "interval": self.interval,
            "parameter_info": self.parameter_info,
            "baseline_error": self.baseline_error,
            "extended_error": self.extended_error,
            "gain": self.gain,
            "unexplained": self.unexplained,
            "candidates": self.candidates,
            "signatures": self.signatures,
            "decision": self.decision,
            "search": self.search,
            "summary": self.summary,
            "timing": self.timing,
        }
        return _jsonable(d)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _refit(fit: JointFit, ev: Evaluator, fold_of: np.ndarray) -> JointFit:
    """The same set fitted again on another set of runs (after outliers went back in)."""
    (new,) = drive([lm(fit.causes, fit.z)], ev)
    drive([lofo(new, fold_of, list(range(ev.n)))], ev)
    return new


def _fold_of(runs: Sequence[MeasuredRun]) -> np.ndarray:
    freqs = sorted({r.frequency_hz for r in runs})
    return np.array([freqs.index(r.frequency_hz) for r in runs])


def diagnose(runs: Iterable[Any], params: RigParams | None = None, causes: Sequence[str] | None = None,
             max_causes: int = 3, executor: Executor | None = None, cluster: str | None = None) -> Diagnosis:
    """Diagnose a measured sweep against the model with ``params`` (the baseline).

    ``runs``: objects or dicts with frequency_hz, command_pct, valves, periods
    and record or harmonics. ``causes`` restricts the catalogue. Every simulation
    runs on ``executor`` (a rig.model.executor executor), else on the Dask
    scheduler ``cluster`` (or $RIG_DASK_SCHEDULER), else on the local cores.
    """
    with using(executor, cluster) as ex:
        diag = _diagnose(runs, params, causes, max_causes)
        diag.timing["executor"] = {"kind": "dask" if isinstance(ex, DaskExecutor) else "local",
                                   "address": getattr(ex, "address", None), "cores": ex.cores}
    return diag


def _diagnose(runs: Iterable[Any], params: RigParams | None, causes: Sequence[str] | None,
              max_causes: int) -> Diagnosis:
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
            raise DiagnosisInputError(f"unknown cause(s) {', '.join(sorted(unknown))}; known: {', '.join(c.name for c in cat)}")
        cat = [c for c in cat if c.name in causes]
    W, sigma = weights(mruns, TOLERANCE)
    from rig.diagnose.outliers import noisy_runs

    noisy = noisy_runs(mruns)  # not good to the chain's accuracy: the accuracy checks do not rest on them
    timing: dict = {"preparation_s": time.perf_counter() - t_start}

    # Baseline on every run; suspects set aside.
    ev_all = Evaluator(mruns, params, W)
    (base_all,) = ev_all.evaluate([Request({})])
    base_h = list(base_all.harmonics)
    suspect = suspects(mruns, base_h)
    fitted = [i for i in range(len(mruns)) if i not in suspect]
    baseline_within = within_accuracy([mruns[i] for i in fitted if i not in noisy], [base_h[i] for i in fitted if i not in noisy])

    def search_on(idx: list[int]):
        sub = [mruns[i] for i in idx]
        ev = Evaluator(sub, params, W[idx])
        s = Search(ev, cat, max_causes=max_causes)
        if baseline_within:
            (b,) = ev.evaluate([Request({})])
            f0 = JointFit((), np.zeros(0), b)
            f0.heldout_Rw, f0.heldout_R = b.Rw.copy(), b.R.copy()
            return ev, s, None, f0
        res = s.run()
        return ev, s, res, res.final

    t0 = time.perf_counter()
    ev, search, res, final = search_on(fitted)
    search_idx = list(fitted)
    timing["search_s"] = time.perf_counter() - t0

    # Confirm the suspects with the fitted model; explained ones go back in.
    (ext_all,) = ev_all.evaluate([Request(final.values())])
    outlier_idx, why = confirm(mruns, ext_all.harmonics, fitted, suspect)
    back = [i for i in suspect if i not in outlier_idx]
    if back:
        fitted = sorted(fitted + back)
        baseline_within = within_accuracy([mruns[i] for i in fitted if i not in noisy], [base_h[i] for i in fitted if i not in noisy])
        sub = [mruns[i] for i in fitted]
        ev = Evaluator(sub, params, W[fitted])
        if final.k:
            final = _refit(final, ev, _fold_of(sub))
        (ext_all,) = ev_all.evaluate([Request(final.values())])
    if final.k and not final.interval_z:
        drive([profile(final, ev.W, [r.frequency_hz for r in ev.runs])], ev)
    a = _assess(mruns, fitted, base_all, ext_all, final, baseline_within, noisy)

    # The outlier step before the veto: runs that cannot speak for the chain's
    # accuracy (their own noise, hum on a harmonic, a miss far beyond the others') do not veto a fit
    # the other runs support; they become outliers and the set is fitted again without them.
    if final.k and a.worsened:
        from rig.diagnose.outliers import vetoing_outliers

        chk = [i for i in fitted if i not in noisy]
        veto = vetoing_outliers([mruns[i] for i in chk], [base_h[i] for i in chk], [a.ext_h[i] for i in chk], ext_all.Rw[chk])
        if veto:
            gone = [chk[j] for j in veto]
            why.update({chk[j]: w for j, w in veto.items()})
            outlier_idx = sorted(outlier_idx + gone)
            fitted = [i for i in fitted if i not in gone]
            sub = [mruns[i] for i in fitted]
            ev = Evaluator(sub, params, W[fitted])
            final = _refit(final, ev, _fold_of(sub))
            drive([profile(final, ev.W, [r.frequency_hz for r in ev.runs])], ev)
            (ext_all,) = ev_all.evaluate([Request(final.values())])
            baseline_within = within_accuracy([mruns[i] for i in fitted if i not in noisy], [base_h[i] for i in fitted if i not in noisy])
            a = _assess(mruns, fitted, base_all, ext_all, final, baseline_within, noisy)
    fit_runs, b_sub, e_sub, ext_h = a.fit_runs, a.b_sub, a.e_sub, a.ext_h
    base_err, ext_err, n_obs, val0, val1 = a.base_err, a.ext_err, a.n_obs, a.val0, a.val1
    extended_within, worsened, fit_to_floor, red, verdict = a.extended_within, a.worsened, a.fit_to_floor, a.red, a.verdict
    chain_floor = float(np.sqrt(np.mean(CHAIN**2)))

    rejected = None
    if final.k and worsened and res is not None:
        # The chosen set makes a metric worse: it never counts. The best smaller or other set
        # that was tried, makes nothing worse and passes the first-cause rule takes its place.
        fallback = _fallback(res, search, fit_runs, b_sub, final)
        if fallback is not None:
            rejected = {"causes": [cause_entry(final, i) for i in range(len(final.causes))],
                        "why": "it makes " + "; ".join(worsened) + " worse beyond the chain's accuracy where the baseline was within it"}
            final = fallback
            if not final.interval_z:
                drive([profile(final, ev.W, [r.frequency_hz for r in ev.runs])], ev)
            (ext_all,) = ev_all.evaluate([Request(final.values())])
            ext_h = list(ext_all.harmonics)
            e_sub = [ext_h[i] for i in fitted]
            ext_err = model_error(fit_runs, e_sub)
            val1 = final.validated_w()
            ext_err.update({"residual_rms": float(np.sqrt(np.mean(ext_all.R[fitted] ** 2))), "validated_residual_rms": final.validated_tol(),
                            "noise_weighted_rms": float(np.sqrt(np.mean(ext_all.Rw[fitted] ** 2))), "validated_noise_weighted_rms": val1,
                            "bic": bic(float(np.sum(ext_all.Rw[fitted] ** 2)), n_obs, final.k)})
            chk = [j for j, i in enumerate(fitted) if i not in noisy]
            extended_within = within_accuracy([fit_runs[j] for j in chk], [e_sub[j] for j in chk])
            worsened = []
            fit_to_floor = float(np.sqrt(np.mean(ext_all.R[[fitted[j] for j in chk]] ** 2))) / chain_floor
            red = rules.reduction(val0, val1)
            verdict = rules.verdict(baseline_within, extended_within, final.k, red, worsened, fit_to_floor)
    chosen = final
    if final.k and verdict == "unexplained":
        rejected = {"causes": [cause_entry(final, i) for i in range(len(final.causes))],
                    "why": ("it makes " + "; ".join(worsened) + " worse beyond the chain's accuracy where the baseline was within it"
                            if worsened else f"it cuts the validated error by only {100 * red:.0f} %")}
        chosen = JointFit((), np.zeros(0), None)
    cause_list = [cause_entry(chosen, i) for i in range(len(chosen.causes))]

    # Look-alike sets in probabilities (posterior.py): every set the search fitted,
    # weighted by its BIC; the sets within AMBIGUOUS_FACTOR of the chosen one are named beside it.
    from rig.diagnose import posterior as pst

    post = pst.posterior([res.baseline, *res.tried], sigma[search_idx] / TOLERANCE[None, :]) if res is not None else []
    p_chosen = pst.probability_of(post, chosen.names) if post else None
    for c in cause_list:
        c["probability"] = p_chosen
        c["marginal_probability"] = pst.marginal(post, c["cause"]) if post else None
    ambiguous = []
    next_exp: list[dict] = []
    next_read: list[dict] = []
    if res is not None and chosen.k:
        riv = pst.rivals(post, chosen.names)
        alts = [r.fit for r in riv]
        for alt in alts:  # fitted by the search, on its runs
            if alt.k and not alt.interval_z:
                drive([profile(alt, search.ev.W, [r.frequency_hz for r in search.ev.runs])], search.ev)
        ambiguous = [{"causes": [{**cause_entry(a, i), "probability": r.probability,
                                  "marginal_probability": pst.marginal(post, a.causes[i].name)} for i in range(len(a.causes))],
                      "probability": r.probability, "validated_error": a.validated_w(), "bic": search.bic(a),
                      "why": (f"{'+'.join(a.names)} (probability {r.probability:.2g}) against {'+'.join(chosen.names)} "
                              f"({p_chosen:.2g}): odds {(p_chosen or 0.0) / r.probability:.2g} to 1, within the factor "
                              f"{pst.AMBIGUOUS_FACTOR:g} under which the data do not tell sets apart; validated error "
                              f"{a.validated_w():.3g} vs {chosen.validated_w():.3g} noise units")} for r, a in zip(riv, alts)]
        if alts:
            from rig.diagnose.experiment import propose, readings

            t0 = time.perf_counter()
            lead = [(chosen.names, chosen.values(), p_chosen or 0.0)] + [(a.names, a.values(), r.probability) for r, a in zip(riv[:2], alts[:2])]
            next_exp = propose(params, [(n, v) for n, v, _ in lead], measured={r.point for r in mruns})
            next_read = readings(params, lead)
            timing["next_experiment_s"] = time.perf_counter() - t0

    # What is left: where and by how much the model still misses.
    model_for_rest = e_sub if chosen.k else b_sub
    rest_rows = [{"frequency_hz": r.frequency_hz, "command_pct": r.command_pct, "valves": r.mode, **run_discrepancy(r.harmonics, h)}
                 for r, h in zip(fit_runs, model_for_rest)]
    unexplained = unexplained_words(verdict, rest_rows, ext_err if chosen.k else base_err, describe(rest_rows))

    outliers = [{"file": mruns[i].source, "frequency_hz": mruns[i].frequency_hz, "command_pct": mruns[i].command_pct,
                 "valves": mruns[i].mode, "why": why[i]} for i in outlier_idx]

    gain = {"error_reduction_pct": 100 * red if chosen.k else 0.0,
            "fitted_error_reduction_pct": 100 * rules.reduction(base_err["residual_rms"], ext_err["residual_rms"]) if chosen.k else 0.0}
    e_used = ext_err if chosen.k else base_err
    for k in ("amplitude_pct", "phase_deg", "peak_bias_gain"):
        gain[k] = {"before_rms": base_err[f"{k}_rms"], "after_rms": e_used[f"{k}_rms"],
                   "reduction_pct": 100 * rules.reduction(base_err[f"{k}_rms"], e_used[f"{k}_rms"]),
                   "before_max": base_err[f"{k}_max"], "after_max": e_used[f"{k}_max"]}
    gain["per_point"] = [
        {"frequency_hz": b["frequency_hz"], "command_pct": b["command_pct"],
         **{f"{k}_before": b[k] for k in ("amplitude_pct_single", "amplitude_pct_dual", "phase_deg_single", "phase_deg_dual", "peak_bias_gain_diff")},
         **{f"{k}_after": e[k] for k in ("amplitude_pct_single", "amplitude_pct_dual", "phase_deg_single", "phase_deg_dual", "peak_bias_gain_diff")}}
        for b, e in zip(base_err["per_point"], e_used["per_point"])
    ]

    signatures = signature_table(fit_runs, b_sub)
    if chosen.k:
        after = signature_table(fit_runs, e_sub)
        signatures["after_fit"] = {k: after[k] for k in ("runs", "by_frequency", "by_command", "by_mode", "description")}

    decision = {
        "verdict": verdict,
        "rule": _rule_words(verdict, baseline_within, red, worsened, fit_to_floor, chosen, rejected),
        "baseline_within_accuracy": baseline_within,
        "extended_within_accuracy": extended_within if chosen.k else baseline_within,
        "baseline_max_amplitude_pct": base_err["amplitude_pct_max"],
        "baseline_max_phase_deg": base_err["phase_deg_max"],
        "agreement_threshold": {"amplitude_pct": rules.ACCURACY_AMPLITUDE_PCT, "phase_deg": rules.ACCURACY_PHASE_DEG},
        "min_validated_reduction_pct": 100 * rules.MIN_REDUCTION,
        "validated_reduction_pct": 100 * red if math.isfinite(red) else None,
        "fit_check": {"residual_rms": ext_err["residual_rms"], "chain_floor_rms": chain_floor, "ratio": fit_to_floor,
                      "limit": rules.FIT_FLOOR_FACTOR},
        "worsened_metrics": worsened,
        "rejected_fit": rejected,
        "validation": f"leave one frequency out ({len({r.frequency_hz for r in fit_runs})} folds)",
        "information_criterion": "BIC of the noise-weighted residual (unknown variance, floored at the noise)",
        "noise": {"median_sigma_amplitude_pct": 100 * float(np.median(sigma[:, 0])),
                  "median_sigma_phase_deg": math.degrees(float(np.median(sigma[:, 1]))),
                  "median_sigma_distortion_pct": 100 * float(np.median(sigma[:, 2:]))},
        "residual_units": "tolerance units: one unit = 0.5 % amplitude, 0.5° phase, 0.5 % of the fundamental (harmonics 2-3); "
                          "noise units: one standard error of the chain's measured noise per component",
    }
    decision["chain_bias"] = _chain_bias_words(chosen, ev, fitted, mruns)
    decision["not_accuracy_checked"] = [{"file": mruns[i].source, "frequency_hz": mruns[i].frequency_hz,
                                         "command_pct": mruns[i].command_pct, "valves": mruns[i].mode, "why": w}
                                        for i, w in noisy.items() if i in fitted]
    if decision["not_accuracy_checked"]:
        decision["rule"] += (f" ({len(decision['not_accuracy_checked'])} run(s) too noisy for the accuracy checks aside: "
                             "decision.not_accuracy_checked)")
    posterior_d = {"prior": pst.PRIOR, "evidence": pst.EVIDENCE, "ambiguous_factor": pst.AMBIGUOUS_FACTOR,
                   "chosen_probability": p_chosen, "odds": pst.odds_words(post),
                   "sets": [{"causes": list(r.names), "probability": r.probability, "bic": r.bic} for r in post[:10]]}
    cands = candidates_table(res, search) if res is not None else []
    timing.update({
        "total_s": time.perf_counter() - t_start,
        "stages_s": res.stage_s if res is not None else {},
        "model_runs": ev_all.model_runs + search.ev.model_runs + (ev.model_runs if ev is not search.ev else 0),
        "batch_calls": ev_all.calls + search.ev.calls + (ev.calls if ev is not search.ev else 0),
    })
    diag = Diagnosis(verdict=verdict, causes=cause_list, ambiguous=ambiguous, outliers=outliers, next_experiment=next_exp,
                     baseline_error=base_err, extended_error=e_used, gain=gain, candidates=cands, signatures=signatures,
                     decision=decision, unexplained=unexplained, search=res.steps if res is not None else [], timing=timing,
                     next_reading=next_read, posterior=posterior_d,
                     runs=mruns, baseline_runs=base_h, extended_runs=ext_h if chosen.k else base_h, outlier_index=outlier_idx)
    diag.summary = summary_paragraph(diag)
    return diag


@dataclass
class _Assessment:
    fit_runs: list
    b_sub: list
    e_sub: list
    ext_h: list
    base_err: dict
    ext_err: dict
    n_obs: int
    val0: float
    val1: float
    extended_within: bool
    worsened: list
    fit_to_floor: float
    red: float
    verdict: str


def _assess(mruns, fitted: list[int], base_all, ext_all, final: JointFit, baseline_within: bool,
            noisy: dict) -> _Assessment:
    """Errors, the fit after the fit and the verdict of ``final`` on the runs ``fitted``; the accuracy
    checks (within accuracy, worse beyond it, the fit against the chain floor) leave ``noisy`` out."""
    fit_runs = [mruns[i] for i in fitted]
    base_h, ext_h = list(base_all.harmonics), list(ext_all.harmonics)
    b_sub, e_sub = [base_h[i] for i in fitted], [ext_h[i] for i in fitted]
    base_err = model_error(fit_runs, b_sub)
    ext_err = model_error(fit_runs, e_sub)
    n_obs = len(fitted) * 6
    val0 = float(np.sqrt(np.mean(base_all.Rw[fitted] ** 2)))
    val1 = final.validated_w() if final.k else val0
    base_rms = float(np.sqrt(np.mean(base_all.R[fitted] ** 2)))
    base_err.update({"residual_rms": base_rms, "validated_residual_rms": base_rms,
                     "noise_weighted_rms": val0, "bic": bic(float(np.sum(base_all.Rw[fitted] ** 2)), n_obs, 0)})
    ext_err.update({"residual_rms": float(np.sqrt(np.mean(ext_all.R[fitted] ** 2))),
                    "validated_residual_rms": final.validated_tol() if final.k else base_err["validated_residual_rms"],
                    "noise_weighted_rms": float(np.sqrt(np.mean(ext_all.Rw[fitted] ** 2))), "validated_noise_weighted_rms": val1,
                    "bic": bic(float(np.sum(ext_all.Rw[fitted] ** 2)), n_obs, final.k)})
    chk = [j for j, i in enumerate(fitted) if i not in noisy]
    c_runs, c_b, c_e = [fit_runs[j] for j in chk], [b_sub[j] for j in chk], [e_sub[j] for j in chk]
    extended_within = within_accuracy(c_runs, c_e)
    worsened = worsened_metrics(c_runs, c_b, c_e) if final.k else []
    chain_floor = float(np.sqrt(np.mean(CHAIN**2)))
    fit_to_floor = float(np.sqrt(np.mean(ext_all.R[[fitted[j] for j in chk]] ** 2))) / chain_floor
    red = rules.reduction(val0, val1)
    verdict = rules.verdict(baseline_within, extended_within, final.k, red, worsened, fit_to_floor)
    return _Assessment(fit_runs, b_sub, e_sub, ext_h, base_err, ext_err, n_obs, val0, val1, extended_within, worsened,
                       fit_to_floor, red, verdict)


def _chain_bias_words(chosen: JointFit, ev: Evaluator, fitted: list[int], mruns) -> dict | None:
    """The chosen set with a chain bias (gain, delay) fitted as a nuisance: how much of what is left it takes."""
    if not chosen.k or chosen.J is None or chosen.heldout_Rw is None or chosen.ev is None or len(chosen.ev.runs) != ev.n:
        return None
    sub = [mruns[i] for i in fitted]
    b = chain_bias.refit(chosen, ev.W, _fold_of(sub), [r.frequency_hz for r in sub])
    if b is None:
        return None
    return {"gain_pct": 100 * b.gain, "delay_us": 1e6 * b.delay_s,
            "limits": {"gain_pct": 100 * chain_bias.GAIN_MAX, "delay_us": 1e6 * chain_bias.DELAY_MAX_S},
            "validated_noise_weighted_rms": b.validated_w(), "validated_noise_weighted_rms_without": chosen.validated_w(),
            "text": (f"{'+'.join(chosen.names)} with {b.words()} (a bias of the measurement chain, not a cause) leaves "
                     f"{b.validated_w():.3g} noise units validated, against {chosen.validated_w():.3g} without it; a further "
                     "cause is named only when it does better than such a bias")}


def _fallback(res, search, fit_runs, b_sub, final: JointFit) -> JointFit | None:
    ok = []
    for f in res.tried:
        if f is final or not f.k or f.ev is None or not f.ev.valid:
            continue
        if len(f.ev.harmonics) != len(fit_runs):  # fitted before suspects went back in: not on these runs
            continue
        if not rules.accept_first(res.baseline.validated_w(), f.validated_w(), search.bic(res.baseline), search.bic(f)).ok:
            continue
        if worsened_metrics(fit_runs, b_sub, f.ev.harmonics):
            continue
        ok.append(f)
    return min(ok, key=lambda f: f.validated_w()) if ok else None


def _rule_words(verdict: str, baseline_within: bool, red: float, worsened: list[str], fit_to_floor: float,
                chosen: JointFit, rejected) -> str:
    acc = f"{rules.ACCURACY_AMPLITUDE_PCT:g} %, {rules.ACCURACY_PHASE_DEG:g}°"
    if verdict == "agrees":
        return f"the baseline agrees with every run (outliers aside) within the chain's accuracy ({acc})"
    names = "+".join(chosen.names)
    if verdict == "explained":
        return (f"{names} brings every run within the chain's accuracy ({acc}), its fitted residual is "
                f"{fit_to_floor:.1f}x the chain floor (<= {rules.FIT_FLOOR_FACTOR:g}x), and it makes no metric worse")
    if verdict == "partly_explained":
        return (f"{names} cuts the validated error by {100 * red:.0f} % (>= {100 * rules.MIN_REDUCTION:.0f} %), "
                f"but the model still misses the chain's accuracy somewhere (fitted residual {fit_to_floor:.1f}x the chain floor)")
    if rejected is not None:
        return f"the best fit ({'+'.join(c['cause'] for c in rejected['causes'])}) does not count: {rejected['why']}"
    return f"no cause cuts the validated error by at least {100 * rules.MIN_REDUCTION:.0f} % with the BIC agreeing"


__all__ = ["diagnose", "Diagnosis", "MIN_REDUCTION"]
