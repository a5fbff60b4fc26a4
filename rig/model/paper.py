"""The paper grid (Meng, Wu, Ni, JVE 2016) and our numbers beside the paper's."""

from __future__ import annotations

from rig.model.params import RigParams
from rig.model.simulate import PointResult, simulate_points

PAPER_FREQUENCIES = [5.0 * k for k in range(1, 11)]
PAPER_COMMANDS = [20.0, 40.0, 60.0, 80.0, 100.0]
# The point whose one-period gains the plot and the Fig. 5 comparison show, and
# the frequency of the Fig. 10 slice (the paper's Fig. 10 is a command sweep).
REFERENCE_POINT = (20.0, 100.0)
FIG10_FREQUENCY = 20.0
FIG8_COMMAND = 100.0


def paper_grid(params: RigParams, periods: int = 8) -> list[PointResult]:
    pts = [(f, c) for f in PAPER_FREQUENCIES for c in PAPER_COMMANDS]
    return simulate_points(params, pts, periods)


def point_row(r: PointResult) -> dict:
    m = r.metrics.summary()
    return {
        "frequency_hz": r.frequency_hz,
        "command_pct": r.command_pct,
        **m,
        "amp_ideal_mm": r.metrics_ideal.amp_dual_mm,
        "improvement_ideal": r.metrics_ideal.improvement,
        "single_h1_amp_mm": r.single.amplitude(1) * 1e3,
        "single_h1_phase_deg": r.single.phase_deg(1),
        "dual_h1_amp_mm": r.dual.amplitude(1) * 1e3,
        "dual_h1_phase_deg": r.dual.phase_deg(1),
    }


def _range_entry(figure, quantity, paper, ours, where):
    lo, hi = ours
    return {
        "figure": figure,
        "quantity": quantity,
        "where": where,
        "paper": list(paper),
        "ours": [round(lo, 4), round(hi, 4)],
        "difference": [round(lo - paper[0], 4), round(hi - paper[1], 4)],
    }


def paper_report(results: list[PointResult]) -> dict:
    """Points, the Fig. 8 / Fig. 10 slices and the comparison table."""
    by = {(r.frequency_hz, r.command_pct): r for r in results}
    ref = by[REFERENCE_POINT]
    fig8 = [by[(f, FIG8_COMMAND)] for f in PAPER_FREQUENCIES]
    fig10 = [by[(FIG10_FREQUENCY, c)] for c in PAPER_COMMANDS]
    comparison = [
        _range_entry(
            "Fig. 5", "gain_s range", (-1.0, 1.0),
            (float(ref.metrics.gain_s.min()), float(ref.metrics.gain_s.max())),
            f"{REFERENCE_POINT[0]:g} Hz, {REFERENCE_POINT[1]:g} %",
        ),
        _range_entry(
            "Fig. 5", "gain_d range", (-0.52, 0.52),
            (ref.metrics.gain_d_min, ref.metrics.gain_d_max),
            f"{REFERENCE_POINT[0]:g} Hz, {REFERENCE_POINT[1]:g} %",
        ),
        _range_entry(
            "Abstract", "improvement added by the second valve", (0.50, 0.70),
            (min(r.metrics.improvement for r in fig8), max(r.metrics.improvement for r in fig8)),
            f"5–50 Hz at {FIG8_COMMAND:g} %",
        ),
        _range_entry(
            "Fig. 10", "peak bias gain", (0.30, 0.46),
            (fig10[0].metrics.peak_bias_gain, fig10[-1].metrics.peak_bias_gain),
            f"20 % and 100 % command at {FIG10_FREQUENCY:g} Hz",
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
