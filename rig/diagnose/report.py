"""The HTML report of a diagnosis: standalone, plotly.js embedded (works offline, no CDN)."""

from __future__ import annotations

import html
import math
from datetime import datetime
from pathlib import Path

import numpy as np

from rig.model.metrics import Harmonics
from rig.diagnose.signatures import peak_bias_gain

_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]


def _esc(x) -> str:
    return html.escape(str(x))


def _num(x, fmt=".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, str):
        return _esc(x)
    return format(x, fmt)


def _series(d, which: str):
    """{(mode, command): (freqs, amplitudes mm, phases deg)} for 'measured', 'baseline' or 'extended'."""
    out: dict = {}
    hs = {"measured": [r.harmonics for r in d.runs], "baseline": d.baseline_runs, "extended": d.extended_runs}[which]
    for r, h in zip(d.runs, hs):
        if not isinstance(h, Harmonics):
            continue
        key = (r.mode, r.command_pct)
        out.setdefault(key, []).append((r.frequency_hz, 1e3 * abs(h.coeffs[0]), math.degrees(np.angle(h.coeffs[0]))))
    res = {}
    for k, v in out.items():
        f, a, p = map(list, zip(*sorted(v)))
        res[k] = (f, a, list(np.degrees(np.unwrap(np.radians(p)))))  # no jumps across ±180°
    return res


def _figures(d) -> list[tuple[str, object]]:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    figs = []
    meas, base, ext = _series(d, "measured"), _series(d, "baseline"), _series(d, "extended")
    cmds = sorted({r.command_pct for r in d.runs})
    modes = [m for m in ("single", "dual") if any(r.mode == m for r in d.runs)]
    ext_label = "+".join(c["cause"] for c in d.causes) if d.causes else "none = baseline"
    ext_name = f"extended ({ext_label})"
    # Amplitude only: an absolute phase plot wraps at ±180° and hides the 0.5° that matter;
    # the phase is shown as a discrepancy below.
    fig = make_subplots(rows=1, cols=len(modes), subplot_titles=[f"{m} valve{'s' if m == 'dual' else ''}" for m in modes])
    for mi, m in enumerate(modes):
        for ci, c in enumerate(cmds):
            col = _COLOURS[ci % len(_COLOURS)]
            for src, style, label in ((meas, dict(mode="markers", marker=dict(size=8, color=col)), "measured"),
                                      (base, dict(mode="lines", line=dict(color=col, dash="dot")), "baseline"),
                                      (ext, dict(mode="lines", line=dict(color=col)), ext_name)):
                if (m, c) not in src:
                    continue
                f, a, _p = src[(m, c)]
                fig.add_trace(go.Scatter(x=f, y=a, name=f"{label}, {c:g} %", legendgroup=f"{label}{c}",
                                         showlegend=mi == 0, **style), row=1, col=mi + 1)
    fig.update_xaxes(title_text="frequency [Hz]")
    fig.update_yaxes(title_text="amplitude [mm]", type="log")
    fig.update_layout(title="Amplitude of harmonic 1: measured (markers), baseline (dotted), extended (solid)", height=460)
    figs.append(("Amplitude of harmonic 1", fig))

    # Discrepancy (measured minus model) against frequency, per command and mode.
    freqs = sorted({r.frequency_hz for r in d.runs})
    out_idx = set(getattr(d, "outlier_index", []))
    fig = make_subplots(rows=2, cols=len(modes), shared_xaxes=True,
                        subplot_titles=[f"amplitude, {m}" for m in modes] + [f"phase, {m}" for m in modes])
    for ci, c in enumerate(cmds):
        col = _COLOURS[ci % len(_COLOURS)]
        for mi, m in enumerate(modes):
            for row, key in ((1, "amplitude_pct"), (2, "phase_deg")):
                for which, dash, label in (("baseline", "dot", "vs baseline"), ("extended", "solid", "vs extended")):
                    rows = sorted((x for x in _per_run(d, which) if x["command_pct"] == c and x["valves"] == m and x["i"] not in out_idx),
                                  key=lambda x: x["frequency_hz"])
                    fig.add_trace(go.Scatter(x=[x["frequency_hz"] for x in rows], y=[x[key] for x in rows], mode="lines+markers",
                                             line=dict(color=col, dash=dash), name=f"{c:g} % {label}", legendgroup=f"{c}{label}",
                                             showlegend=(mi == 0 and row == 1)), row=row, col=mi + 1)
                bad = [x for x in _per_run(d, "baseline") if x["command_pct"] == c and x["valves"] == m and x["i"] in out_idx]
                if bad:
                    fig.add_trace(go.Scatter(x=[x["frequency_hz"] for x in bad], y=[x[key] for x in bad], mode="markers",
                                             marker=dict(symbol="x", size=12, color="black"), name="outlier (left out)",
                                             legendgroup="outlier", showlegend=False), row=row, col=mi + 1)
            for row, tol in ((1, 0.5), (2, 0.5)):
                for y in (-tol, tol):
                    fig.add_hline(y=y, line_dash="dash", line_color="#999", row=row, col=mi + 1)
    fig.update_xaxes(title_text="frequency [Hz]", row=2)
    fig.update_yaxes(title_text="measured/model − 1 [%]", row=1, col=1)
    fig.update_yaxes(title_text="phase measured − model [deg]", row=2, col=1)
    fig.update_layout(title="Discrepancy against frequency: dotted vs baseline, solid vs extended; dashed: the chain's accuracy (±0.5 %, ±0.5°); × outliers",
                      height=680)
    figs.append(("Discrepancy against frequency", fig))

    # Discrepancy against command, before and after the extension.
    fig = make_subplots(rows=2, cols=len(modes), shared_xaxes=True,
                        subplot_titles=[f"amplitude, {m}" for m in modes] + [f"phase, {m}" for m in modes])
    for fi, fz in enumerate(freqs):
        col = _COLOURS[fi % len(_COLOURS)]
        for mi, m in enumerate(modes):
            for row, key in ((1, "amplitude_pct"), (2, "phase_deg")):
                for which, dash, label in (("baseline", "dot", "vs baseline"), ("extended", "solid", "vs extended")):
                    rows = sorted((x for x in _per_run(d, which) if x["frequency_hz"] == fz and x["valves"] == m and x["i"] not in out_idx),
                                  key=lambda x: x["command_pct"])
                    fig.add_trace(go.Scatter(x=[x["command_pct"] for x in rows], y=[x[key] for x in rows],
                                             mode="lines+markers", line=dict(color=col, dash=dash),
                                             name=f"{fz:g} Hz {label}", legendgroup=f"{fz}{label}",
                                             showlegend=(mi == 0 and row == 1)), row=row, col=mi + 1)
    fig.update_xaxes(title_text="command [%]", row=2)
    fig.update_yaxes(title_text="measured/model − 1 [%]", row=1, col=1)
    fig.update_yaxes(title_text="phase measured − model [deg]", row=2, col=1)
    fig.update_layout(title="Discrepancy against command: dotted vs baseline, solid vs extended model", height=640)
    figs.append(("Discrepancy against command", fig))

    # Peak bias gain against frequency and against command.
    fig = make_subplots(rows=1, cols=2, subplot_titles=["against frequency", "against command"])
    pts = _pbg_points(d)
    for ci, c in enumerate(cmds):
        col = _COLOURS[ci % len(_COLOURS)]
        sel = sorted((p for p in pts if p["command_pct"] == c), key=lambda p: p["frequency_hz"])
        for key, style, label in (("measured", dict(mode="markers", marker=dict(size=8, color=col)), "measured"),
                                  ("baseline", dict(mode="lines", line=dict(color=col, dash="dot")), "baseline"),
                                  ("extended", dict(mode="lines", line=dict(color=col)), ext_name)):
            fig.add_trace(go.Scatter(x=[p["frequency_hz"] for p in sel], y=[p[key] for p in sel], name=f"{label}, {c:g} %",
                                     legendgroup=f"pbg{label}{c}", **style), row=1, col=1)
    for fi, fz in enumerate(freqs):
        col = _COLOURS[fi % len(_COLOURS)]
        sel = sorted((p for p in pts if p["frequency_hz"] == fz), key=lambda p: p["command_pct"])
        for key, style, label in (("measured", dict(mode="markers", marker=dict(size=8, color=col, symbol="diamond")), "measured"),
                                  ("baseline", dict(mode="lines", line=dict(color=col, dash="dot")), "baseline"),
                                  ("extended", dict(mode="lines", line=dict(color=col)), ext_name)):
            fig.add_trace(go.Scatter(x=[p["command_pct"] for p in sel], y=[p[key] for p in sel], name=f"{label}, {fz:g} Hz",
                                     legendgroup=f"pbgc{label}{fz}", **style), row=1, col=2)
    fig.update_xaxes(title_text="frequency [Hz]", row=1, col=1)
    fig.update_xaxes(title_text="command [%]", row=1, col=2)
    fig.update_yaxes(title_text="peak bias gain [–]")
    fig.update_layout(title="Peak bias gain: measured (markers), baseline (dotted), extended (solid)", height=480)
    figs.append(("Peak bias gain", fig))

    figs.append(("Candidates", _candidates_figure(d)))
    return figs


CANDIDATE_AXIS_TOP = 10.0  # the candidates' chart ends at this many times the baseline's error


def _candidates_figure(d):
    """Every cause alone, its validated error on a log axis from the best candidate to
    ``CANDIDATE_AXIS_TOP`` × the baseline's. A cause whose fit is far worse than the baseline
    (1e25 noise units: a fit that ran away) is drawn to the top, marked "off scale" with its
    value; before, it stretched the axis to 10^25 and every other bar looked the same."""
    import plotly.graph_objects as go

    names = [c["cause"] for c in d.candidates]
    base_err = d.baseline_error["noise_weighted_rms"]
    values = [c["validated_error"] for c in d.candidates]
    finite = [v for v in values if math.isfinite(v) and v > 0]
    top = CANDIDATE_AXIS_TOP * base_err
    bottom = min([*finite, 0.7 * base_err]) / 2
    shown, text = [], []
    for v in values:
        if not (math.isfinite(v) and v > 0):
            shown.append(top)
            text.append("no result")
        elif v > top:
            shown.append(top)
            text.append(f"{v:.2g} (off scale)")
        else:
            shown.append(v)
            text.append("")
    fig = go.Figure()
    fig.add_trace(go.Bar(x=names, y=shown, text=text, textposition="inside", customdata=values,
                         hovertemplate="%{x}: %{customdata:.3g} noise units<extra></extra>",
                         name="validated error (leave one frequency out)"))
    fig.add_hline(y=base_err, line_dash="dot", annotation_text="baseline")
    fig.add_hline(y=0.7 * base_err, line_dash="dash", annotation_text="30 % reduction")
    fig.update_yaxes(type="log", title_text="validated RMS residual [noise units]",
                     range=[math.log10(bottom), math.log10(top * 1.2)])
    fig.update_layout(title=f"Every cause alone: validated (leave-one-frequency-out) error; "
                            f"axis cut at {CANDIDATE_AXIS_TOP:g}× the baseline", height=420)
    return fig


def _per_run(d, which: str) -> list[dict]:
    from rig.diagnose.signatures import run_discrepancy

    hs = d.baseline_runs if which == "baseline" else d.extended_runs
    return [{"i": i, "frequency_hz": r.frequency_hz, "command_pct": r.command_pct, "valves": r.mode, **run_discrepancy(r.harmonics, h)}
            for i, (r, h) in enumerate(zip(d.runs, hs))]


def _pbg_points(d) -> list[dict]:
    idx = {(r.frequency_hz, r.command_pct, r.mode): i for i, r in enumerate(d.runs)}
    out = []
    for f, c in sorted({r.point for r in d.runs}):
        i, j = idx[(f, c, "single")], idx[(f, c, "dual")]
        row = {"frequency_hz": f, "command_pct": c, "measured": peak_bias_gain(d.runs[i].harmonics, d.runs[j].harmonics)}
        for key, hs in (("baseline", d.baseline_runs), ("extended", d.extended_runs)):
            ok = isinstance(hs[i], Harmonics) and isinstance(hs[j], Harmonics)
            row[key] = peak_bias_gain(hs[i], hs[j]) if ok else float("nan")
        out.append(row)
    return out


def _signature_html(sig: dict) -> str:
    rows = sig["runs"]
    freqs = sorted({r["frequency_hz"] for r in rows})
    cmds = sorted({r["command_pct"] for r in rows})
    parts = ["<table class='sig'><tr><th>valves</th><th>command</th>"
             + "".join(f"<th>{f:g} Hz</th>" for f in freqs) + "</tr>"]
    for m in ("single", "dual"):
        for c in cmds:
            cells = []
            for f in freqs:
                r = next((x for x in rows if x["valves"] == m and x["command_pct"] == c and x["frequency_hz"] == f), None)
                if r is None:
                    cells.append("<td>–</td>")
                    continue
                bad = abs(r["amplitude_pct"]) > 0.5 or abs(r["phase_deg"]) > 0.5
                cells.append(f"<td class='{'off' if bad else ''}'>{_num(r['amplitude_pct'], '+.2f')} %<br>"
                             f"{_num(r['phase_deg'], '+.2f')}°<br><small>THD {_num(r['thd_change_pct'], '+.2f')} pp</small></td>")
            parts.append(f"<tr><td>{m}</td><td>{c:g} %</td>{''.join(cells)}</tr>")
    parts.append("</table>")
    pts = sig["points"]
    parts.append("<p>Peak bias gain, measured − baseline:</p><table class='sig'><tr><th>command</th>"
                 + "".join(f"<th>{f:g} Hz</th>" for f in freqs) + "</tr>")
    for c in cmds:
        cells = "".join(f"<td>{_num(next((p['peak_bias_gain_diff'] for p in pts if p['command_pct'] == c and p['frequency_hz'] == f), float('nan')), '+.4f')}</td>" for f in freqs)
        parts.append(f"<tr><td>{c:g} %</td>{cells}</tr>")
    parts.append("</table>")
    parts.append("<ul>" + "".join(f"<li>{_esc(s)}</li>" for s in sig.get("description", [])) + "</ul>")
    return "".join(parts)


def _candidates_html(d) -> str:
    head = ("<table><tr><th>rank</th><th>cause</th><th>parameter</th><th>value alone</th>"
            "<th>validated error [noise units]</th><th>reduction</th><th>fit</th><th>status</th></tr>")
    rows = []
    for c in d.candidates:
        rows.append(f"<tr class='{_esc(c['status'])}'><td>{c['rank']}</td><td>{_esc(c['cause'])}</td>"
                    f"<td>{_esc(c['symbol'])} [{_esc(c['unit'])}]</td><td>{_num(c['value'])}</td>"
                    f"<td>{_num(c['validated_error'], '.3g')}</td><td>{_num(c['validated_reduction_pct'], '.1f')} %</td>"
                    f"<td>{_esc(c['fit'])}</td><td>{_esc(c['status'])}</td></tr>")
    return head + "".join(rows) + "</table>"


def _causes_html(causes: list[dict]) -> str:
    if not causes:
        return "<p>none</p>"
    rows = ["<table><tr><th>cause</th><th>meaning</th><th>parameter</th><th>value</th><th>95 % interval (joint)</th></tr>"]
    for c in causes:
        for k, v in c["parameters"].items():
            info = c["parameter_info"][k]
            lo, hi = c["interval"][k]
            bound = f" <small>(at the search bound: {', '.join(info['at_search_bound'])})</small>" if info["at_search_bound"] else ""
            rows.append(f"<tr><td>{_esc(c['cause'])}</td><td>{_esc(c['meaning'])}</td><td>{_esc(info['symbol'])} [{_esc(info['unit'])}]</td>"
                        f"<td>{_num(v)}</td><td>[{_num(lo)}, {_num(hi)}]{bound}</td></tr>")
    rows.append("</table>")
    return "".join(rows)


def _findings_html(d) -> str:
    parts = [f"<h2>Causes</h2>{_causes_html(d.causes)}"]
    if d.ambiguous:
        parts.append("<h2>Ambiguous: the data cannot tell these apart</h2>")
        for a in d.ambiguous:
            parts.append(f"<p>{_esc(a['why'])}</p>{_causes_html(a['causes'])}")
    if getattr(d, "next_reading", None):
        parts.append("<h2>Read next (no run needed)</h2>" + "".join(f"<p>{_esc(r['why'])}</p>" for r in d.next_reading))
    if getattr(d, "posterior", {}).get("sets"):
        parts.append(f"<h2>Probabilities of the cause sets fitted</h2><p>prior: {_esc(d.posterior['prior'])}; evidence: "
                     f"{_esc(d.posterior['evidence'])}</p><table><tr><th>causes</th><th>probability</th><th>BIC</th></tr>"
                     + "".join(f"<tr><td>{_esc('+'.join(x['causes']) or 'baseline')}</td><td>{x['probability']:.3g}</td>"
                               f"<td>{x['bic']:.1f}</td></tr>" for x in d.posterior["sets"]) + "</table>")
    if d.next_experiment:
        parts.append("<h2>Measure next</h2><table><tr><th>frequency [Hz]</th><th>command [%]</th><th>valves</th><th>why</th></tr>"
                     + "".join(f"<tr><td>{p['frequency_hz']:g}</td><td>{p['command_pct']:g}</td><td>{_esc(p['valves'])}</td>"
                               f"<td>{_esc(p['why'])}</td></tr>" for p in d.next_experiment) + "</table>")
    parts.append("<h2>Outliers (left out of the fit)</h2>")
    if d.outliers:
        parts.append("<table><tr><th>file</th><th>frequency [Hz]</th><th>command [%]</th><th>valves</th><th>why</th></tr>"
                     + "".join(f"<tr><td>{_esc(o['file'])}</td><td>{o['frequency_hz']:g}</td><td>{o['command_pct']:g}</td>"
                               f"<td>{_esc(o['valves'])}</td><td>{_esc(o['why'])}</td></tr>" for o in d.outliers) + "</table>")
    else:
        parts.append("<p>none</p>")
    u = d.unexplained
    parts.append(f"<h2>Still unexplained</h2><p>{_esc(u['text'])}</p>")
    if u["worst"]:
        parts.append("<table><tr><th>f [Hz]</th><th>c [%]</th><th>valves</th><th>amplitude [%]</th><th>phase [°]</th></tr>"
                     + "".join(f"<tr><td>{w['frequency_hz']:g}</td><td>{w['command_pct']:g}</td><td>{_esc(w['valves'])}</td>"
                               f"<td>{_num(w['amplitude_pct'], '+.2f')}</td><td>{_num(w['phase_deg'], '+.2f')}</td></tr>" for w in u["worst"])
                     + "</table>")
    return "".join(parts)


def _gain_html(d) -> str:
    g = d.gain
    rows = ["<table><tr><th>metric</th><th>baseline RMS</th><th>extended RMS</th><th>reduction</th>"
            "<th>baseline max</th><th>extended max</th></tr>"]
    for k, label in (("amplitude_pct", "amplitude ratio [%]"), ("phase_deg", "phase [deg]"), ("peak_bias_gain", "peak bias gain [–]")):
        x = g[k]
        rows.append(f"<tr><td>{label}</td><td>{_num(x['before_rms'], '.4f')}</td><td>{_num(x['after_rms'], '.4f')}</td>"
                    f"<td>{_num(x['reduction_pct'], '.1f')} %</td><td>{_num(x['before_max'], '.4f')}</td><td>{_num(x['after_max'], '.4f')}</td></tr>")
    # the reduction is that of the noise-weighted residuals (rig.diagnose.diagnosis: baseline
    # against the extended model's leave-one-frequency-out error), so those are its columns; before,
    # the row showed the tolerance-scaled residuals beside it (98.3 % from its columns, 98.8 % said)
    rows.append(f"<tr><td>all residuals, noise-weighted [noise units] (extended: validated)</td>"
                f"<td>{_num(d.baseline_error['noise_weighted_rms'], '.4g')}</td>"
                f"<td>{_num(d.extended_error.get('validated_noise_weighted_rms', d.baseline_error['noise_weighted_rms']), '.4g')}</td>"
                f"<td>{_num(g['error_reduction_pct'], '.1f')} %</td><td></td><td></td></tr>")
    rows.append("</table>")
    rows.append("<details><summary>Per point: error before → after</summary><table><tr><th>f [Hz]</th><th>c [%]</th>"
                "<th>amplitude single [%]</th><th>amplitude dual [%]</th><th>phase single [°]</th><th>phase dual [°]</th>"
                "<th>peak bias gain</th></tr>")
    for p in g["per_point"]:
        cells = "".join(f"<td>{_num(p[k + '_before'], '+.3f')} → {_num(p[k + '_after'], '+.3f')}</td>"
                        for k in ("amplitude_pct_single", "amplitude_pct_dual", "phase_deg_single", "phase_deg_dual", "peak_bias_gain_diff"))
        rows.append(f"<tr><td>{p['frequency_hz']:g}</td><td>{p['command_pct']:g}</td>{cells}</tr>")
    rows.append("</table></details>")
    return "".join(rows)


from rig.report_style import CSS as _CSS  # noqa: E402 - shared with the commissioning report


def render_report(d, title: str = "Diagnosis") -> str:
    from plotly.offline import get_plotlyjs

    figs = _figures(d)
    fig_html = "".join(f"<h2>{_esc(name)}</h2>" + fig.to_html(full_html=False, include_plotlyjs=False) for name, fig in figs)
    names = ", ".join(c["cause"] for c in d.causes) or "none"
    verdict = f"Verdict: <b>{_esc(d.verdict)}</b> — causes: {_esc(names)}"
    t = d.timing
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title>
<style>{_CSS}</style>
<script type="text/javascript">{get_plotlyjs()}</script>
</head><body>
<h1>{_esc(title)}</h1>
<p><small>{datetime.now().isoformat(timespec='seconds')} · {len(d.runs)} runs · diagnosis {t['total_s']:.1f} s, {t['model_runs']} model runs</small></p>
<p class="verdict">{verdict}</p>
<p class="para">{_esc(d.summary)}</p>
{_findings_html(d)}
<h2>Decision</h2><p>{_esc(d.decision['rule'])}. Validation: {_esc(d.decision['validation'])}.
Verdicts: <i>agrees</i> when the baseline is within {d.decision['agreement_threshold']['amplitude_pct']:g} % and
{d.decision['agreement_threshold']['phase_deg']:g}° on every run (outliers aside); <i>explained</i> when the extended model is;
<i>partly_explained</i> when the causes cut the validated error by at least {d.decision['min_validated_reduction_pct']:.0f} %
but the model still misses; <i>unexplained</i> otherwise. A fit that makes a metric worse beyond accuracy never counts.
Fit check: fitted residual {d.decision['fit_check']['ratio']:.2f}× the chain floor.</p>
<h2>Gain</h2>{_gain_html(d)}
<h2>Signature table (measured vs baseline)</h2>
<p>Each cell: amplitude ratio − 1, phase difference of harmonic 1, change of total harmonic distortion. Shaded: beyond 0.5 % or 0.5°.</p>
{_signature_html(d.signatures)}
<h2>Candidates</h2>{_candidates_html(d)}
{fig_html}
</body></html>
"""


def write_report(d, path: str | Path, title: str = "Diagnosis") -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(render_report(d, title), encoding="utf-8")
    tmp.replace(path)
    return path
