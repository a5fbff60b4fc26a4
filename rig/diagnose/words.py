"""The diagnosis in words and tables: cause entries, the candidates table, the summary, what is left."""

from __future__ import annotations

import math

from rig.diagnose import rules
from rig.diagnose.joint import JointFit


def _offset(fit: JointFit, i: int) -> int:
    return sum(len(c.params) for c in fit.causes[:i])


def cause_entry(fit: JointFit, i: int) -> dict:
    """One entry of ``causes``: the cause, its parameters, their joint 95 % intervals."""
    c = fit.causes[i]
    o = _offset(fit, i)
    params, interval, info = {}, {}, {}
    for j, q in enumerate(c.params):
        params[q.field] = q.from_z(float(fit.z[o + j]))
        if fit.interval_z:
            lo, hi = fit.interval_z[o + j]
            interval[q.field] = [q.from_z(lo), q.from_z(hi)]
            at_bound = fit.at_bound[o + j]
        else:
            interval[q.field] = [math.nan, math.nan]
            at_bound = []
        info[q.field] = {"symbol": q.symbol, "unit": q.unit, "confidence": 0.95, "at_search_bound": at_bound,
                         "search_range": [q.low, q.high], "null_value": q.null if math.isfinite(q.null) else "inf"}
    return {"cause": c.name, "parameters": params, "interval": interval, "parameter_info": info,
            "physics": c.physics, "meaning": c.words}


def candidates_table(res, search) -> list[dict]:
    """Every cause alone: its best screened value and validated error (and its joint fit if it had one)."""
    out = []
    base_val = res.baseline.validated_w()
    chosen = set(res.final.names)
    for name, sc in res.screens.items():
        c = sc.cause
        single = search.tried.get((name,))
        if single is not None and single.ev is not None and single.ev.valid:
            value = c.primary.from_z(float(single.z[0]))
            val = single.validated_w()
            how = "joint fit (Levenberg-Marquardt by simulation)"
        elif sc.best >= 0:
            value = c.primary.from_z(float(sc.z[sc.best]))
            val = sc.val_w
            how = "screening grid only"
        else:
            value, val, how = math.nan, math.nan, "no runnable value in the range"
        red = rules.reduction(base_val, val)
        out.append({"cause": name, "parameter": c.primary.field, "symbol": c.primary.symbol, "unit": c.primary.unit,
                    "value": value, "validated_error": val, "validated_reduction_pct": 100 * red if math.isfinite(red) else math.nan,
                    "search_range": [c.primary.low, c.primary.high], "fit": how,
                    "status": "selected" if name in chosen else "not selected"})
    out.sort(key=lambda x: x["validated_error"] if math.isfinite(x["validated_error"]) else math.inf)
    for rank, x in enumerate(out, 1):
        x["rank"] = rank
    return out


def _fmt(v: float, unit: str) -> str:
    return f"{v:.4g}" if unit == "-" else f"{v:.3g} {unit}"


def unexplained_words(verdict: str, rows: list[dict], err: dict, description: list[str]) -> dict:
    """Where and by how much the model (extended, or the baseline) still misses, in plain words."""
    acc_a, acc_p = rules.ACCURACY_AMPLITUDE_PCT, rules.ACCURACY_PHASE_DEG
    misses = [r for r in rows if abs(r["amplitude_pct"]) > acc_a or abs(r["phase_deg"]) > acc_p]
    worst = sorted(misses, key=lambda r: -max(abs(r["amplitude_pct"]) / acc_a, abs(r["phase_deg"]) / acc_p))[:5]
    if verdict in ("agrees", "explained"):
        text = "nothing: every run is within the chain's accuracy"
    else:
        text = (f"{len(misses)} of {len(rows)} runs are still beyond the chain's accuracy: up to "
                f"{err['amplitude_pct_max']:.2f} % in amplitude and {err['phase_deg_max']:.2f}° in phase. "
                "Signature of what is left: " + "; ".join(description) + ".")
    return {"text": text, "runs_beyond_accuracy": len(misses),
            "worst": [{k: r[k] for k in ("frequency_hz", "command_pct", "valves", "amplitude_pct", "phase_deg")} for r in worst],
            "signature": description}


def summary_paragraph(d) -> str:
    be = d.baseline_error
    desc = "; ".join(d.signatures.get("description", []))
    head = (f"Against the baseline model, the measured runs differ by up to {be['amplitude_pct_max']:.2f} % in amplitude "
            f"and {be['phase_deg_max']:.2f}° in phase (RMS {be['amplitude_pct_rms']:.2f} %, {be['phase_deg_rms']:.2f}°). "
            f"Signature: {desc}.")
    if d.outliers:
        head += (f" {len(d.outliers)} run(s) disagree with their neighbours in a way no cause explains and are left out: "
                 + ", ".join(f"{o['file']} ({o['frequency_hz']:g} Hz, {o['command_pct']:g} %, {o['valves']})" for o in d.outliers) + ".")
    v = d.verdict
    if v == "agrees":
        return head + " Verdict: agrees — the baseline model is within the chain's accuracy on every run."
    parts = []
    for c in d.causes:
        ps = []
        for k, val in c["parameters"].items():
            info = c["parameter_info"][k]
            lo, hi = c["interval"][k]
            ps.append(f"{info['symbol']} = {_fmt(val, info['unit'])} (95 % interval {_fmt(lo, info['unit'])} to {_fmt(hi, info['unit'])})")
        parts.append(f"{c['cause']} ({c['meaning']}): " + ", ".join(ps))
    g = d.gain
    if v == "explained":
        text = (f" Verdict: explained by {len(d.causes)} cause(s) — " + "; ".join(parts) + f". Together they cut the validated "
                f"(leave-one-frequency-out) error by {g['error_reduction_pct']:.0f} %, the amplitude error from "
                f"{g['amplitude_pct']['before_rms']:.2f} % to {g['amplitude_pct']['after_rms']:.2f} % RMS and the phase error from "
                f"{g['phase_deg']['before_rms']:.2f}° to {g['phase_deg']['after_rms']:.2f}°; every run is now within the chain's accuracy.")
    elif v == "partly_explained":
        text = (" Verdict: partly explained — " + "; ".join(parts) + f" cut the validated error by {g['error_reduction_pct']:.0f} %, "
                f"but the model still misses: {d.unexplained['text']}")
    else:
        text = " Verdict: unexplained — " + d.decision["rule"] + ". " + d.unexplained["text"]
    if d.ambiguous:
        text += (" Ambiguous: " + "; ".join(a["why"] for a in d.ambiguous) + ".")
    if d.next_experiment:
        text += (" To tell them apart, measure next: " + "; ".join(
            f"{p['frequency_hz']:g} Hz, {p['command_pct']:g} %, {p['valves']}" for p in d.next_experiment) + ".")
    for r in getattr(d, "next_reading", [])[:1]:
        text += f" Or, without a run: {r['why']}."
    post = getattr(d, "posterior", {})
    if post.get("odds"):
        text += f" Probabilities of the cause sets fitted (prior {post['prior']}): {post['odds']}."
    return head + text


__all__ = ["cause_entry", "candidates_table", "summary_paragraph", "unexplained_words"]
