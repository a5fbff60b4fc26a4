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
    return {k: tuple(map(list, zip(*sorted(v)))) for k, v in out.items()}


def _figures(d) -> list[tuple[str, object]]:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    figs = []
    meas, base, ext = _series(d, "measured"), _series(d, "baseline"), _series(d, "extended")
    cmds = sorted({r.command_pct for r in d.runs})
    modes = [m for m in ("single", "dual") if any(r.mode == m for r in d.runs)]
    ext_name = f"extended ({d.cause})" if d.cause != "none" else "extended (none = baseline)"
    for qi, (qname, unit) in enumerate((("Amplitude of harmonic 1", "mm"), ("Phase of harmonic 1", "deg"))):
        fig = make_subplots(rows=1, cols=len(modes), subplot_titles=[f"{m} valve{'s' if m == 'dual' else ''}" for m in modes])
        for mi, m in enumerate(modes):
            for ci, c in enumerate(cmds):
                col = _COLOURS[ci % len(_COLOURS)]
                show = mi == 0
                for src, style, label in ((meas, dict(mode="markers", marker=dict(size=8, color=col)), "measured"),
                                          (base, dict(mode="lines", line=dict(color=col, dash="dot")), "baseline"),
                                          (ext, dict(mode="lines", line=dict(color=col)), ext_name)):
                    if (m, c) not in src:
                        continue
                    f, a, p = src[(m, c)]
                    fig.add_trace(go.Scatter(x=f, y=a if qi == 0 else p, name=f"{label}, {c:g} %", legendgroup=f"{label}{c}",
                                             showlegend=show, **style), row=1, col=mi + 1)
        fig.update_xaxes(title_text="frequency [Hz]")
        fig.update_yaxes(title_text=f"{qname.split()[0].lower()} [{unit}]", type="log" if qi == 0 else "linear")
        fig.update_layout(title=f"{qname}: measured (markers), baseline (dotted), extended (solid)", height=460)
        figs.append((qname, fig))

    # Discrepancy against command, before and after the extension.
    fig = make_subplots(rows=2, cols=len(modes), shared_xaxes=True,
                        subplot_titles=[f"amplitude, {m}" for m in modes] + [f"phase, {m}" for m in modes])
    freqs = sorted({r.frequency_hz for r in d.runs})
    for fi, fz in enumerate(freqs):
        col = _COLOURS[fi % len(_COLOURS)]
        for mi, m in enumerate(modes):
            for row, key in ((1, "amplitude_pct"), (2, "phase_deg")):
                for err, dash, label in ((d.baseline_error, "dot", "vs baseline"), (d.extended_error, "solid", "vs extended")):
                    rows = sorted((x for x in _per_run(d, err) if x["frequency_hz"] == fz and x["valves"] == m), key=lambda x: x["command_pct"])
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

    # Candidates.
    names = [c["cause"] for c in d.candidates]
    base_err = d.baseline_error["residual_rms"]
    fig = go.Figure()
    fig.add_trace(go.Bar(x=names, y=[c["validated_error"] for c in d.candidates], name="validated error (leave one frequency out)"))
    fig.add_trace(go.Bar(x=names, y=[c["fitted_error"] for c in d.candidates], name="fitted error (all runs)"))
    fig.add_hline(y=base_err, line_dash="dot", annotation_text="baseline")
    fig.add_hline(y=0.7 * base_err, line_dash="dash", annotation_text="30 % reduction")
    fig.update_yaxes(type="log", title_text="RMS residual [tolerance units]")
    fig.update_layout(title="Every cause tried: validated and fitted error", barmode="group", height=420)
    figs.append(("Candidates", fig))
    return figs


def _per_run(d, err: dict) -> list[dict]:
    from rig.diagnose.signatures import run_discrepancy

    hs = d.baseline_runs if err is d.baseline_error else d.extended_runs
    return [{"frequency_hz": r.frequency_hz, "command_pct": r.command_pct, "valves": r.mode, **run_discrepancy(r.harmonics, h)}
            for r, h in zip(d.runs, hs)]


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
    head = ("<table><tr><th>rank</th><th>cause</th><th>parameter</th><th>value</th><th>95 % interval</th>"
            "<th>validated error</th><th>reduction</th><th>AIC</th><th>BIC</th><th>status</th><th>why</th></tr>")
    rows = []
    for c in d.candidates:
        lo, hi = c["interval"]
        rows.append(f"<tr class='{_esc(c['status'])}'><td>{c['rank']}</td><td>{_esc(c['cause'])}</td>"
                    f"<td>{_esc(c['symbol'])} [{_esc(c['unit'])}]</td><td>{_num(c['value'])}</td>"
                    f"<td>[{_num(lo)}, {_num(hi)}]</td><td>{_num(c['validated_error'], '.3g')}</td>"
                    f"<td>{_num(c['validated_reduction_pct'], '.1f')} %</td><td>{_num(c['aic'], '.1f')}</td>"
                    f"<td>{_num(c['bic'], '.1f')}</td><td>{_esc(c['status'])}</td><td>{_esc(c.get('reason', ''))}</td></tr>")
    return head + "".join(rows) + "</table>"


def _gain_html(d) -> str:
    g = d.gain
    rows = ["<table><tr><th>metric</th><th>baseline RMS</th><th>extended RMS</th><th>reduction</th>"
            "<th>baseline max</th><th>extended max</th></tr>"]
    for k, label in (("amplitude_pct", "amplitude ratio [%]"), ("phase_deg", "phase [deg]"), ("peak_bias_gain", "peak bias gain [–]")):
        x = g[k]
        rows.append(f"<tr><td>{label}</td><td>{_num(x['before_rms'], '.4f')}</td><td>{_num(x['after_rms'], '.4f')}</td>"
                    f"<td>{_num(x['reduction_pct'], '.1f')} %</td><td>{_num(x['before_max'], '.4f')}</td><td>{_num(x['after_max'], '.4f')}</td></tr>")
    rows.append(f"<tr><td>all residuals (validated)</td><td>{_num(d.baseline_error['residual_rms'], '.4g')}</td>"
                f"<td>{_num(d.extended_error['validated_residual_rms'], '.4g')}</td><td>{_num(g['error_reduction_pct'], '.1f')} %</td><td></td><td></td></tr>")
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


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.5em} h2{font-size:1.2em;margin-top:2em;border-bottom:1px solid #ccc}
.verdict{font-size:1.3em;padding:.6em 1em;background:#eef5ff;border-left:5px solid #1f77b4}
.para{font-size:1.05em;line-height:1.5}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em} td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f4f4f4} td:first-child,td:nth-child(2){text-align:left}
table.sig td{text-align:center} td.off{background:#fff0e0}
tr.selected{background:#e8f7e8} tr.runner-up{background:#fbfbe8}
small{color:#666}
"""


def render_report(d, title: str = "Diagnosis") -> str:
    from plotly.offline import get_plotlyjs

    figs = _figures(d)
    fig_html = "".join(f"<h2>{_esc(name)}</h2>" + fig.to_html(full_html=False, include_plotlyjs=False) for name, fig in figs)
    if d.cause == "none":
        verdict = "Cause: <b>none</b> — no extension explains the data better than the baseline by a significant margin"
    else:
        (name, value), = d.parameters.items()
        lo, hi = d.interval[name]
        info = d.parameter_info[name]
        verdict = (f"Cause: <b>{_esc(d.cause)}</b> — {_esc(info['symbol'])} = {_num(value)} {_esc(info['unit'])} "
                   f"(95 % interval {_num(lo)} … {_num(hi)})")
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
<h2>Decision</h2><p>{_esc(d.decision['rule'])}. Validation: {_esc(d.decision['validation'])}.
Threshold: the baseline is accepted if every run agrees within {d.decision['agreement_threshold']['amplitude_pct']:g} % and
{d.decision['agreement_threshold']['phase_deg']:g}°, or if no extension cuts the validated error by at least
{d.decision['min_validated_reduction_pct']:.0f} %. {_esc(d.decision.get('tie') or '')}</p>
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
