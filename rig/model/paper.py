"""The paper grid (Meng, Wu, Ni, JVE 2016) and our numbers beside the paper's.

Two models: the baseline (spec §3's Bernoulli tee) and the paper variant
(docs/model.md, "The paper variant"), whose two parameters are fitted to the
paper's simulated Figs. 5 and 10 (``fit_paper_variant``; ``python -m rig.model.paper --fit``).
"""

from __future__ import annotations

import math
from typing import Any

from rig.model.params import RigParams
from rig.model.simulate import PointResult, simulate_points

PAPER_FREQUENCIES = [5.0 * k for k in range(1, 11)]
PAPER_COMMANDS = [20.0, 40.0, 60.0, 80.0, 100.0]
# The point whose one-period gains the plot and the Fig. 5 comparison show, and
# the frequency of the Fig. 10 slice (the paper's Fig. 10 is a command sweep).
REFERENCE_POINT = (20.0, 100.0)
FIG10_FREQUENCY = 20.0
FIG8_COMMAND = 100.0


# The paper's simulated numbers the variant is fitted to, and the tolerances the fit must meet.
FIT_TARGETS = (  # (figure, quantity, frequency, command, target, tolerance)
    ("Fig. 10", "peak_bias_gain", 20.0, 20.0, 0.30, 0.05),
    ("Fig. 10", "peak_bias_gain", 20.0, 100.0, 0.46, 0.05),
    ("Fig. 5", "gain_d_min", 20.0, 100.0, -0.52, 0.06),
    ("Fig. 5", "gain_d_max", 20.0, 100.0, 0.52, 0.06),
)
# The fit's result (python -m rig.model.paper --fit prints it again; tests/unit/test_model_paper_variant.py
# checks that it still meets every target).
PAPER_VARIANT = {"confluence_coefficient": 0.7807, "tee_bore": 2.707e-3}
PAPER_VARIANT_FORMULATION = (
    "confluence coefficient: where both valves feed one chamber, each valve's conductance is "
    "alpha_eff*C_i, alpha_eff = 1 - (1 - alpha)*2 q_a q_b/(q_a^2 + q_b^2) (alpha at equal branch flows, 1 as "
    "one jet vanishes; the merging jets lose lambda = 1/alpha_eff^2 - 1 times their own orifice drop, "
    "so the loss scales with the orifice's pressure drop and the bias gain has a part flat in "
    "command); the spec's Bernoulli tee (its loss scales with the merged flow squared: the part "
    "growing with command) is kept, with its bore refitted"
)
PAPER_VARIANT_SOURCES = {
    "confluence_coefficient": "fitted (with tee_bore) to the paper's simulated Fig. 10 at 20 % and 100 % and "
                              "Fig. 5's gain_d at 20 Hz / 100 %, least squares weighted by the tolerances "
                              "0.05 and 0.06; mostly set by Fig. 10 at 20 %, the flat part",
    "tee_bore": "fitted with confluence_coefficient (same fit); mostly set by Fig. 10 at 100 %, the part "
                "growing with command; the spec's 2.5 mm was calibrated to the abstract's headline alone",
}


def paper_variant_params(params: RigParams) -> RigParams:
    return params.with_updates(**PAPER_VARIANT)


def _fit_values(params: RigParams, alpha: float, bore: float) -> list[float]:
    p = params.with_updates(confluence_coefficient=alpha, tee_bore=bore)
    by = {(r.frequency_hz, r.command_pct): r for r in simulate_points(p, sorted({(f, c) for _, _, f, c, _, _ in FIT_TARGETS}))}
    out = []
    for _, q, f, c, _, _ in FIT_TARGETS:
        m = by[(f, c)].metrics
        out.append(float(m.peak_bias_gain if q == "peak_bias_gain" else getattr(m, q)))
    return out


def fit_paper_variant(params: RigParams) -> dict:
    """Least squares of (ours - paper) / tolerance over FIT_TARGETS in (alpha, tee_bore)."""
    import numpy as np
    from scipy.optimize import least_squares

    tgt = np.array([t[4] for t in FIT_TARGETS])
    tol = np.array([t[5] for t in FIT_TARGETS])
    sol = least_squares(lambda x: (np.array(_fit_values(params, x[0], x[1] * 1e-3)) - tgt) / tol,
                        [0.8, 2.8], bounds=([0.3, 2.0], [1.0, 6.0]), diff_step=1e-3)
    return {"confluence_coefficient": float(sol.x[0]), "tee_bore": float(sol.x[1] * 1e-3),
            "values": _fit_values(params, sol.x[0], sol.x[1] * 1e-3), "targets": tgt.tolist()}


def paper_grid(params: RigParams, periods: int = 8) -> list[PointResult]:
    pts = [(f, c) for f in PAPER_FREQUENCIES for c in PAPER_COMMANDS]
    return simulate_points(params, pts, periods)


def point_row(r: PointResult) -> dict:
    m = r.metrics.summary()
    return {
        "frequency_hz": r.frequency_hz,
        "command_pct": r.command_pct,
        **m,
        "cavitated": r.cavitated,
        "amp_ideal_mm": r.metrics_ideal.amp_dual_mm,
        "improvement_ideal": r.metrics_ideal.improvement,
        "single_h1_amp_mm": r.single.amplitude(1) * 1e3,
        "single_h1_phase_deg": r.single.phase_deg(1),
        "dual_h1_amp_mm": r.dual.amplitude(1) * 1e3,
        "dual_h1_phase_deg": r.dual.phase_deg(1),
    }


# How far our range may sit from the paper's before ``rig paper`` flags a miss: the paper's
# numbers are read off its figures (about 0.05 on a gain axis); the abstract's range is a
# statement, so ours must lie inside it to within rounding.
FIGURE_TOLERANCE = 0.05
STATED_TOLERANCE = 0.005


def paper_flag(paper, ours, tolerance: float, how: str = "ends") -> dict:
    """Does a range of ours agree with the paper's? ``how``: "ends", each end within ``tolerance``
    of the paper's (a range the paper plots, e.g. gain_d ±0.52); "within", ours inside the
    paper's range widened by ``tolerance`` (a range the paper states, e.g. 50–70 %).
    Returns {"agrees", "off_by" (how far the worst end is from where it should be), "tolerance", "check"}.
    One function for every model column of the table (the baseline, a paper variant, ...)."""
    (plo, phi), (lo, hi) = paper, ours
    if how == "ends":
        off = max(abs(lo - plo), abs(hi - phi))
    elif how == "within":
        off = max(plo - lo, hi - phi, 0.0)
    else:
        raise ValueError(f"how={how!r} must be 'ends' or 'within'")
    return {"agrees": bool(off <= tolerance), "off_by": round(float(off), 4), "tolerance": tolerance, "check": how}


def flag_text(flag: dict) -> str:
    """'agrees' or 'MISS: 0.14 off (±0.05)', for the table on the terminal."""
    if flag["agrees"]:
        return "agrees"
    return f"MISS: {flag['off_by']:.2f} off (±{flag['tolerance']:g})"


def _range_entry(figure, quantity, paper, ours, where, tolerance=FIGURE_TOLERANCE, how="ends"):
    lo, hi = ours
    flag = paper_flag(paper, (lo, hi), tolerance, how)
    return {
        "figure": figure,
        "quantity": quantity,
        "where": where,
        "paper": list(paper),
        "ours": [round(lo, 4), round(hi, 4)],
        "difference": [round(lo - paper[0], 4), round(hi - paper[1], 4)],
        **flag,
        "test": "inside the paper's range" if how == "within" else "each end within the tolerance",
        "miss": not flag["agrees"],
    }


def paper_report(results: list[PointResult], variant: list[PointResult] | None = None,
                 variant_params: RigParams | None = None) -> dict:
    """Points, the Fig. 8 / Fig. 10 slices and the comparison table; with ``variant`` (the paper
    variant's grid) also its ``paper_variant`` block with the same entries."""
    out = _report(results)
    if variant is not None:
        v = _report(variant)
        params: dict[str, dict[str, Any]] = {k: {"value": getattr(variant_params, k) if variant_params else val,
                      "unit": "m" if k == "tee_bore" else "-", "source": PAPER_VARIANT_SOURCES[k]}
                  for k, val in PAPER_VARIANT.items()}
        alpha = float(params["confluence_coefficient"]["value"])
        params["confluence_coefficient"]["confluence_loss_lambda"] = round(1 / alpha**2 - 1, 4)
        out["paper_variant"] = {
            "formulation": PAPER_VARIANT_FORMULATION,
            "parameters": params,
            "tee_epsilon": round(variant_params.tee_epsilon, 4) if variant_params else None,
            "fig8_vs_frequency": v["fig8_vs_frequency"],
            "fig10_vs_command": v["fig10_vs_command"],
            "paper_comparison": v["paper_comparison"],
            "cavitated_points": v["cavitated_points"],
            "points": v["points"],
        }
    return out


def _report(results: list[PointResult]) -> dict:
    by = {(r.frequency_hz, r.command_pct): r for r in results}
    ref = by[REFERENCE_POINT]
    fig8 = [by[(f, FIG8_COMMAND)] for f in PAPER_FREQUENCIES]
    fig10 = [by[(FIG10_FREQUENCY, c)] for c in PAPER_COMMANDS]
    comparison = [
        _range_entry(
            "Fig. 5", "gain_s range", (-1.0, 1.0),
            (float(ref.metrics.gain_s.min()), float(ref.metrics.gain_s.max())),
            f"{REFERENCE_POINT[0]:g} Hz, {REFERENCE_POINT[1]:g} %", 0.01,
        ),
        _range_entry(
            "Fig. 5", "gain_d range", (-0.52, 0.52),
            (ref.metrics.gain_d_min, ref.metrics.gain_d_max),
            f"{REFERENCE_POINT[0]:g} Hz, {REFERENCE_POINT[1]:g} %", 0.06,
        ),
        _range_entry(
            "Abstract", "improvement added by the second valve", (0.50, 0.70),
            (min(r.metrics.improvement for r in fig8), max(r.metrics.improvement for r in fig8)),
            f"5–50 Hz at {FIG8_COMMAND:g} %", STATED_TOLERANCE, "within",
        ),
        _range_entry(
            "Fig. 10", "peak bias gain", (0.30, 0.46),
            (fig10[0].metrics.peak_bias_gain, fig10[-1].metrics.peak_bias_gain),
            f"20 % and 100 % command at {FIG10_FREQUENCY:g} Hz", 0.05,
        ),
    ]
    return {
        "points": [point_row(r) for r in results],
        "fig8_vs_frequency": {
            "command_pct": FIG8_COMMAND,
            "frequency_hz": [r.frequency_hz for r in fig8],
            "peak_bias_gain": [r.metrics.peak_bias_gain for r in fig8],
            "improvement": [r.metrics.improvement for r in fig8],
        },
        "fig10_vs_command": {
            "frequency_hz": FIG10_FREQUENCY,
            "command_pct": [r.command_pct for r in fig10],
            "peak_bias_gain": [r.metrics.peak_bias_gain for r in fig10],
            "improvement": [r.metrics.improvement for r in fig10],
        },
        "paper_comparison": comparison,
        "cavitated_points": sum(r.cavitated for r in results),
    }


def plot_paper(results: list[PointResult], path) -> None:
    """Gains over one period (Figs. 5–6) and peak bias gain vs frequency and command (Figs. 8, 10)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r.frequency_hz, r.command_pct): r for r in results}
    ref = by[REFERENCE_POINT].metrics
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    phase = ref.phase_t * REFERENCE_POINT[0] * 360
    ax.plot(phase, ref.gain_s, label="gain_s (single)")
    ax.plot(phase, ref.gain_d, label="gain_d (added by valve 2)")
    ax.plot(phase, ref.gain_e, label="bias gain gain_e", lw=2)
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set(xlabel="phase in one period [°]", ylabel="gain [–]",
           title=f"Gains over one period, {REFERENCE_POINT[0]:g} Hz / {REFERENCE_POINT[1]:g} %")
    ax.legend(fontsize=8)
    ax = axes[1]
    for c in PAPER_COMMANDS:
        ax.plot(PAPER_FREQUENCIES, [by[(f, c)].metrics.peak_bias_gain for f in PAPER_FREQUENCIES], "o-", label=f"{c:g} %")
    ax.set(xlabel="frequency [Hz]", ylabel="peak bias gain [–]", title="Peak bias gain vs frequency (Fig. 8)")
    ax.legend(fontsize=8, title="command")
    ax = axes[2]
    for f in (5.0, 20.0, 50.0):
        ax.plot(PAPER_COMMANDS, [by[(f, c)].metrics.peak_bias_gain for c in PAPER_COMMANDS], "o-", label=f"{f:g} Hz")
    ax.axhspan(0.30, 0.46, color="tab:red", alpha=0.08, label="paper 0.30–0.46")
    ax.set(xlabel="command [%]", ylabel="peak bias gain [–]", title="Peak bias gain vs command (Fig. 10)")
    ax.legend(fontsize=8)
    fig.suptitle("Dual-valve EHES baseline model (sink flow at the tees)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """``python -m rig.model.paper --fit``: fit the paper variant's parameters again and print them."""
    import argparse

    from rig.model.params import load_params

    ap = argparse.ArgumentParser(prog="python -m rig.model.paper")
    ap.add_argument("--fit", action="store_true", help="fit the paper variant to the paper's simulated figures")
    args = ap.parse_args(argv)
    if not args.fit:
        ap.print_help()
        return 2
    r = fit_paper_variant(load_params())
    a = r["confluence_coefficient"]
    print(f"confluence_coefficient = {a:.4f} (confluence loss lambda = {1 / a**2 - 1:.3f}), "
          f"tee_bore = {r['tee_bore'] * 1e3:.3f} mm")
    for (fig, q, f, c, tgt, tol), val in zip(FIT_TARGETS, r["values"]):
        print(f"  {fig} {q} at {f:g} Hz / {c:g} %: {val:+.4f} (paper {tgt:+.2f} ± {tol:g})")
    return 0 if math.isfinite(a) else 1


if __name__ == "__main__":
    raise SystemExit(main())
