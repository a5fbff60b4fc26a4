"""Diagnosis from a paper's summary figures: ``rig diagnose --summary FILE.csv``.

A summary figure gives a few peak bias gains (frequency, command, value, reading
uncertainty), not a sweep. This module fits a handful of one- and two-parameter
hypotheses to such numbers with the model's batch API and says which agree,
which are ruled out, and which the numbers cannot tell apart. It is separate
from the sweep diagnosis (rig.diagnose.diagnosis) on purpose: the peak bias gain
is a ratio of dual to single motion, so everything that scales both alike is
invisible in it, and a handful of numbers supports only a handful of parameters.

CSV: ``#`` lines are comments; columns frequency_hz, command_pct, peak_bias_gain,
uncertainty (one standard deviation, > 0) and optionally source.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import ConfigError, SimulationError, not_text
from rig.model.metrics import point_metrics
from rig.model.params import RigParams
from rig.model.simulate import run_spec, simulate_batch


@dataclass(frozen=True)
class SummaryRow:
    frequency_hz: float
    command_pct: float
    peak_bias_gain: float
    uncertainty: float
    source: str = ""


# Hypotheses: (name, [(field, lower, upper, start)], physical reading). "none" is the baseline.
HYPOTHESES = [
    ("none", [], "the baseline (spec §3's Bernoulli tee)"),
    ("valve_mismatch", [("valve2_gain_ratio", 0.3, 1.02, 0.85)], "valve 2 opens g2 x valve 1: a dual deficit flat in command"),
    ("confluence", [("confluence_coefficient", 0.3, 1.0, 0.85)],
     "the paper variant's confluence loss alone: a dual deficit flat in command"),
    ("junction_loss", [("junction_loss", 0.0, 10.0, 0.5)], "tee loss on the merged flow's head: grows with command"),
    ("supply_droop", [("pump_flow", 5e-5, 2e-3, 3e-4)], "a pump smaller than the dual demand: grows with command"),
    ("tee_bore", [("tee_bore", 1.9e-3, 6e-3, 2.5e-3)], "a different tee bore: scales the part growing with command"),
    ("confluence+tee_bore", [("confluence_coefficient", 0.3, 1.0, 0.8), ("tee_bore", 1.9e-3, 6e-3, 2.8e-3)],
     "the paper variant's two parameters refitted to the measurements"),
    ("valve_mismatch+tee_bore", [("valve2_gain_ratio", 0.3, 1.02, 0.85), ("tee_bore", 1.9e-3, 6e-3, 2.8e-3)],
     "a weaker valve 2 and a different tee bore"),
]
# Causes whose effect on the peak bias gain is checked at a typical value (are they visible at all?).
VISIBILITY = {"sensor_gain": 1.05, "measurement_delay": 1e-3, "supply_pressure": 6.3e6, "tank_pressure": 3e5,
              "bulk_modulus": 3e8, "leakage_coefficient": 5e-12, "coulomb_friction": 150.0,
              "valve_time_constant": 1e-3, "valve2_lag": 1e-3, "spool_overlap": 5e-5}


def load_summary(path: str | Path) -> list[SummaryRow]:
    """Read the CSV; a bad row is a ConfigError naming the file, the line and the column."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(not_text(f"--summary {path}", err, "a CSV of frequency_hz, command_pct, peak_bias_gain, "
                                   "uncertainty")) from None
    except OSError as err:
        raise ConfigError(f"--summary {path}: {err.strerror}") from None
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ConfigError(f"--summary {path}: no header and no rows")
    reader = csv.DictReader([ln for _, ln in lines])
    need = ("frequency_hz", "command_pct", "peak_bias_gain", "uncertainty")
    missing = [c for c in need if c not in (reader.fieldnames or [])]
    if missing:
        raise ConfigError(f"--summary {path}: missing column(s) {', '.join(missing)}; need {', '.join(need)}")
    rows = []
    for (lineno, _), rec in zip(lines[1:], reader):
        vals = {}
        for c in need:
            try:
                vals[c] = float(rec[c])
            except (TypeError, ValueError):
                raise ConfigError(f"--summary {path}, line {lineno}: {c} = {rec[c]!r} is not a number") from None
            if not math.isfinite(vals[c]):
                raise ConfigError(f"--summary {path}, line {lineno}: {c} = {rec[c]!r} is not finite")
        if vals["uncertainty"] <= 0:
            raise ConfigError(f"--summary {path}, line {lineno}: uncertainty must be > 0")
        if not (0 < vals["frequency_hz"] and 0 < vals["command_pct"] <= 100):
            raise ConfigError(f"--summary {path}, line {lineno}: frequency_hz must be > 0 and command_pct in (0, 100]")
        rows.append(SummaryRow(vals["frequency_hz"], vals["command_pct"], vals["peak_bias_gain"],
                               vals["uncertainty"], (rec.get("source") or "").strip()))
    if len(rows) < 2:
        raise ConfigError(f"--summary {path}: {len(rows)} row(s); at least 2 are needed")
    return rows


def predict(params: RigParams, rows: list[SummaryRow]) -> tuple[np.ndarray, bool]:
    """Peak bias gain of the model at each row, and whether any run cavitated.
    Raises SimulationError for a run that is not a result (end stop)."""
    specs = [run_spec(params, r.frequency_hz, r.command_pct, m) for r in rows for m in ("single", "dual")]
    hs = simulate_batch(specs)
    out = np.array([point_metrics(hs[2 * i], hs[2 * i + 1]).peak_bias_gain for i in range(len(rows))])
    return out, any(h.cavitated for h in hs)


def _chi2(pred, rows) -> float:
    return float(sum(((p - r.peak_bias_gain) / r.uncertainty) ** 2 for p, r in zip(pred, rows)))


def _fit(base: RigParams, rows, fields) -> dict:
    from scipy.optimize import least_squares

    y = np.array([r.peak_bias_gain for r in rows])
    s = np.array([r.uncertainty for r in rows])
    lo = np.array([f[1] for f in fields])
    hi = np.array([f[2] for f in fields])
    scale = hi - lo

    def params_at(u):
        return base.with_updates(**{f[0]: float(lo[i] + u[i] * scale[i]) for i, f in enumerate(fields)})

    def resid(u):
        try:
            return (predict(params_at(u), rows)[0] - y) / s
        except (SimulationError, ConfigError):
            return np.full(len(rows), 1e3)

    u0 = np.array([(f[3] - f[1]) / (f[2] - f[1]) for f in fields])
    sol = least_squares(resid, u0, bounds=(0.0, 1.0), diff_step=1e-3, x_scale=0.1)
    p = params_at(sol.x)
    pred, cav = predict(p, rows)
    # 1-sigma from the Jacobian of the scaled residuals; a singular J^T J means the numbers
    # cannot fix the parameters separately.
    jtj = sol.jac.T @ sol.jac
    sig: list[float | None] = [None] * len(fields)
    identifiable = bool(np.linalg.matrix_rank(jtj, tol=1e-8 * max(1.0, float(np.max(np.abs(jtj))))) == len(fields))
    corr = None
    if identifiable:
        cov = np.linalg.inv(jtj)
        sig = [float(math.sqrt(max(cov[i, i], 0.0)) * scale[i]) for i in range(len(fields))]
        if len(fields) == 2:
            corr = float(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]))
    return {"parameters": {f[0]: float(getattr(p, f[0])) for f in fields},
            "sigma": {f[0]: sig[i] for i, f in enumerate(fields)},
            "at_bound": [f[0] for i, f in enumerate(fields) if sol.x[i] < 1e-3 or sol.x[i] > 1 - 1e-3],
            "identifiable": identifiable, "correlation": corr, "prediction": pred.tolist(),
            "chi2": _chi2(pred, rows), "cavitated": cav}


def diagnose_summary(rows: list[SummaryRow], base: RigParams, hypotheses: list[str] | None = None,
                     visibility_check: bool = True) -> dict:
    """Fit every hypothesis (or those named), rank by AIC, and say what the numbers can and cannot tell apart."""
    from scipy.stats import chi2 as chi2_dist

    n = len(rows)
    out = []
    for name, fields, reading in HYPOTHESES:
        if hypotheses is not None and name not in hypotheses and name != "none":
            continue
        k = len(fields)
        if k >= n:
            continue
        if k == 0:
            pred, cav = predict(base, rows)
            r = {"parameters": {}, "sigma": {}, "at_bound": [], "identifiable": True, "correlation": None,
                 "prediction": pred.tolist(), "chi2": _chi2(pred, rows), "cavitated": cav}
        else:
            r = _fit(base, rows, fields)
        dof = n - k
        r.update(hypothesis=name, reading=reading, n_parameters=k, dof=dof,
                 p_value=float(chi2_dist.sf(r["chi2"], dof)), aic=r["chi2"] + 2 * k)
        out.append(r)
    usable = [h for h in out if not h["cavitated"]]
    if not usable:
        raise SimulationError("every hypothesis cavitated at these points: the model cannot judge them")
    best = min(usable, key=lambda h: h["aic"])
    for h in out:
        h["delta_aic"] = h["aic"] - best["aic"]
        h["agrees"] = h["p_value"] >= 0.05 and not h["cavitated"]
    alike = [h["hypothesis"] for h in usable if h is not best and h["delta_aic"] < 2.0 and h["agrees"]]
    baseline = next(h for h in out if h["hypothesis"] == "none")
    if baseline["agrees"] and best["hypothesis"] == "none":
        verdict = "agrees"
    elif best["agrees"]:
        verdict = "explained"
    else:
        verdict = "unexplained"
    # What the numbers cannot see: causes that move no row by a tenth of its uncertainty.
    base_pred = np.array(baseline["prediction"])
    smallest = min(r.uncertainty for r in rows)
    visibility: dict[str, dict[str, Any]] = {}
    for field, value in (VISIBILITY.items() if visibility_check else ()):
        try:
            pred, _ = predict(base.with_updates(**{field: value}), rows)
            visibility[field] = {"value": value, "largest_change": float(np.max(np.abs(pred - base_pred)))}
        except (SimulationError, ConfigError) as err:
            visibility[field] = {"value": value, "largest_change": None, "error": str(err).split("\n")[0]}
    invisible = [f for f, v in visibility.items() if v["largest_change"] is not None and v["largest_change"] < 0.1 * smallest]
    return {
        "verdict": verdict,
        "best": best["hypothesis"],
        "best_parameters": best["parameters"],
        "best_sigma": best["sigma"],
        "best_p_value": best["p_value"],
        "indistinguishable_from_best": alike,
        "ruled_out": [h["hypothesis"] for h in out if h["p_value"] < 0.01],
        "hypotheses": out,
        "rows": [r.__dict__ for r in rows],
        "invisible_causes": invisible,
        "visibility": visibility,
        "limits": _limits(n, alike, invisible),
    }


def _limits(n: int, alike: list[str], invisible: list[str]) -> list[str]:
    out = [
        f"{n} numbers fix at most {n - 1} parameters with a test left over; two-parameter hypotheses "
        f"keep {n - 2} degree(s) of freedom, so 'agrees' is a weak statement.",
        "The peak bias gain compares dual with single runs: whatever scales both alike (sensor gain, "
        "supply pressure, tank pressure, a common delay) does not show in it at all.",
        "Ranges read off a figure carry no per-frequency shape; a rise or fall within the range is not tested.",
    ]
    if alike:
        out.append("Alike on these numbers (within 2 of the best AIC and agreeing): " + ", ".join(alike) +
                   ". A flat dual-mode deficit is a weaker valve 2 or a confluence loss; only a measurement "
                   "of each valve alone, or of the dual flow at a fixed pressure, separates them.")
    if invisible:
        out.append("Not visible here at typical values: " + ", ".join(invisible) + ".")
    return out


def render(d: dict) -> str:
    lines = [f"verdict: {d['verdict']} (best: {d['best']}, p = {d['best_p_value']:.2f})"]
    for k, v in d["best_parameters"].items():
        s = d["best_sigma"].get(k)
        lines.append(f"  {k} = {v:.4g}" + (f" ± {s:.2g} (1 sigma)" if s is not None else " (not identifiable alone)"))
    if d["indistinguishable_from_best"]:
        lines.append("indistinguishable from the best: " + ", ".join(d["indistinguishable_from_best"]))
    lines.append("")
    lines.append(f"{'hypothesis':<24} {'chi2':>8} {'dof':>4} {'p':>6} {'dAIC':>6}  parameters / note")
    for h in d["hypotheses"]:
        par = ", ".join(f"{k} = {v:.4g}" + (f"±{h['sigma'][k]:.2g}" if h["sigma"].get(k) else "")
                        for k, v in h["parameters"].items())
        note = " CAVITATED (refused)" if h["cavitated"] else ""
        note += " at bound: " + ", ".join(h["at_bound"]) if h["at_bound"] else ""
        lines.append(f"{h['hypothesis']:<24} {h['chi2']:8.2f} {h['dof']:4d} {h['p_value']:6.3f} {h['delta_aic']:6.2f}  {par}{note}")
    lines.append("")
    lines.append(f"{'row':<52} {'measured':>12} " + " ".join(f"{h['hypothesis'][:10]:>10}" for h in d["hypotheses"]))
    for i, r in enumerate(d["rows"]):
        where = f"{r['frequency_hz']:g} Hz {r['command_pct']:g} % {r['source'][:34]}"
        lines.append(f"{where:<52} {r['peak_bias_gain']:6.3f}±{r['uncertainty']:.3f} " +
                     " ".join(f"{h['prediction'][i]:10.3f}" for h in d["hypotheses"]))
    lines.append("")
    lines.extend("limit: " + s for s in d["limits"])
    return "\n".join(lines)
