"""Offline HTML reports of studies: plotly figures with plotly.js inlined (no network needed)."""

from __future__ import annotations

import html
import os
from pathlib import Path

import numpy as np

from rig.errors import ConfigError, RigError
from rig.study.envelope import EnvelopeResult
from rig.study.runner import METRICS
from rig.study.sensitivity import OUTPUTS, SensitivityResult

POINT_AXES = ("frequency_hz", "command_pct")


def _page(title: str, intro: list[str], figures: list) -> str:
    parts = []
    for i, fig in enumerate(figures):
        parts.append(fig.to_html(full_html=False, include_plotlyjs=True if i == 0 else False))
    body = "\n".join(f"<p>{html.escape(line)}</p>" for line in intro)
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:sans-serif;margin:1.5em;max-width:1200px} p{margin:.3em 0}</style>"
            f"</head><body><h1>{html.escape(title)}</h1>{body}\n" + "\n".join(parts) + "</body></html>")


def _write(path: str | Path, text: str) -> None:
    p = Path(path)
    tmp = p.with_name(f".{p.name}.part")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, p)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise RigError(f"cannot write {p}: {err.strerror or err}") from None


def check_report(path: str | Path | None) -> None:
    if path is None:
        return
    p = Path(path)
    if p.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"--report {p}: the file must end in .html")
    if not p.parent.is_dir():
        raise ConfigError(f"--report {p}: the folder {p.parent} does not exist")


def envelope_axes(res_axes: list[str], chosen: list[str] | None) -> tuple[str, str]:
    """The two heatmap axes: chosen (varied fields or frequency_hz/command_pct), else the first two
    varied fields, else the one varied field against frequency."""
    allowed = list(res_axes) + list(POINT_AXES)
    if chosen:
        if len(chosen) != 2 or chosen[0] == chosen[1]:
            raise ConfigError(f"--axes {','.join(chosen)}: give two different names X,Y")
        for c in chosen:
            if c not in allowed:
                raise ConfigError(f"--axes {c!r} is neither a varied field nor frequency_hz/command_pct; "
                                  f"choose from {', '.join(allowed)}")
        return chosen[0], chosen[1]
    return (res_axes[0], res_axes[1]) if len(res_axes) >= 2 else (res_axes[0], "frequency_hz")


def _frame(res: EnvelopeResult) -> dict[str, np.ndarray]:
    rows = res.rows()
    cols = res.columns
    return {c: np.array([r[i] for r in rows], dtype=object if c == "status" else float) for i, c in enumerate(cols)}


def _worst_map(x: np.ndarray, y: np.ndarray, z: np.ndarray, worst=np.nanmin):
    """z over the (x, y) grid, the worst value over every other dimension; NaN where none is valid."""
    xs, ys = np.unique(x), np.unique(y)
    out = np.full((ys.size, xs.size), np.nan)
    ix, iy = np.searchsorted(xs, x), np.searchsorted(ys, y)
    for j in range(ys.size):
        for i in range(xs.size):
            sel = (ix == i) & (iy == j) & np.isfinite(z)
            if sel.any():
                out[j, i] = worst(z[sel])
    return xs, ys, out


def envelope_report(res: EnvelopeResult, path: str | Path, axes: tuple[str, str], threshold_pct: float,
                    command_line: str = "") -> None:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    d = _frame(res)
    xa, ya = axes
    others = [a.name for a in res.axes if a.name not in axes]
    panels = [p for p in res.points] if not set(axes) & set(POINT_AXES) else [None]
    figures = []
    for metric, label, scale, worst in (("improvement", "improvement [%]", 100.0, np.nanmin),
                                        ("peak_bias_gain", "peak bias gain [-]", 1.0, np.nanmax)):
        titles = [f"{f:g} Hz / {c:g} %" for f, c in panels] if panels[0] is not None else ["all points"]
        n_cmds = len({pt[1] for pt in panels}) if panels[0] is not None else 1
        cols = n_cmds if n_cmds <= 4 else min(3, len(panels))  # one row per frequency
        nrows = -(-len(panels) // cols)
        fig = make_subplots(rows=nrows, cols=cols, subplot_titles=titles, horizontal_spacing=0.08)
        for k, pt in enumerate(panels):
            sel = np.ones(len(d[xa]), bool) if pt is None else (d["frequency_hz"] == pt[0]) & (d["command_pct"] == pt[1])
            xs, ys, z = _worst_map(d[xa][sel], d[ya][sel], d[metric][sel] * scale, worst)
            fig.add_trace(go.Heatmap(x=xs, y=ys, z=z, coloraxis="coloraxis",
                                     hovertemplate=f"{xa}=%{{x:.4g}}<br>{ya}=%{{y:.4g}}<br>{label}=%{{z:.4g}}<extra></extra>"),
                          row=k // cols + 1, col=k % cols + 1)
        worst_word = "lowest" if worst is np.nanmin else "highest"
        fig.update_layout(title=f"{label} over {xa} × {ya}" + (f" ({worst_word} over {', '.join(others)})" if others else ""),
                          coloraxis={"colorbar": {"title": label}}, height=320 * nrows + 80)
        fig.update_xaxes(title_text=xa)
        fig.update_yaxes(title_text=ya)
        figures.append(fig)
    # the region: the second valve adds at least X % at every frequency, command and other field
    xs, ys, zmin = _worst_map(d[xa], d[ya], d["improvement"] * 100.0, np.nanmin)
    ok = np.where(np.isnan(zmin), np.nan, (zmin >= threshold_pct).astype(float))
    region = go.Figure(go.Heatmap(x=xs, y=ys, z=ok, zmin=0, zmax=1, showscale=False,
                                  colorscale=[[0, "#d9d9d9"], [1, "#1a9850"]], customdata=zmin,
                                  hovertemplate=f"{xa}=%{{x:.4g}}<br>{ya}=%{{y:.4g}}<br>lowest improvement %{{customdata:.3g}} %<extra></extra>"))
    region.add_trace(go.Contour(x=xs, y=ys, z=zmin, contours={"start": threshold_pct, "end": threshold_pct,
                                                              "coloring": "lines", "showlabels": True},
                                colorscale=[[0, "black"], [1, "black"]], line={"width": 2}, showscale=False,
                                hoverinfo="skip"))
    n_ok = int(np.nansum(ok))
    region.update_layout(title=f"green: improvement ≥ {threshold_pct:g} % at every frequency × command"
                               + (f" and every {', '.join(others)}" if others else "") + f" ({n_ok} of {ok.size} cells)",
                         xaxis_title=xa, yaxis_title=ya, height=500)
    figures.insert(0, region)
    fails = res.failed
    intro = [f"Command: {command_line}" if command_line else "",
             f"{len(res.grid)} grid points × {len(res.points)} (f, c) points, single and dual: "
             f"{2 * len(res.grid) * len(res.points)} model runs.",
             "Varied: " + "; ".join(f"{a.name} {a.low:g}…{a.high:g} ({len(a.values)} values)" for a in res.axes),
             (f"{fails} rows have no metrics (end stop or divergence; see the status column); "
              "their cells are blank." if fails else "Every run gave a result."),
             "Metrics are the model's (rig.model.metrics.point_metrics) and are as good as the model's "
             "parameters; the golden grid checks the model to 0.01 % in amplitude at the paper's rig." ]
    _write(path, _page("Dual-valve operating envelope", [s for s in intro if s], figures))


def sensitivity_report(res: SensitivityResult, path: str | Path, command_line: str = "") -> None:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    names = [a.name for a in res.axes]
    figures = []
    for k, (f, c) in enumerate(res.points):
        outs = [o for o in OUTPUTS if (k, o) in res.indices]
        fig = make_subplots(rows=1, cols=len(outs), subplot_titles=outs)
        for j, out in enumerate(outs):
            idx = res.indices[(k, out)]
            bars: tuple[tuple[str, str | None, str], ...]
            if res.method == "sobol":
                bars = (("S1", "S1_conf", "first order S1"), ("ST", "ST_conf", "total order ST"))
            else:
                bars = (("mu_star", "mu_star_conf", "μ* (mean |effect|)"), ("sigma", None, "σ (interaction / nonlinearity)"))
            for col, conf, label in bars:
                err = {"type": "data", "array": idx[conf]} if conf else None
                fig.add_trace(go.Bar(x=names, y=idx[col], error_y=err, name=label, legendgroup=label,
                                     showlegend=j == 0, marker_color="#4575b4" if col in ("S1", "mu_star") else "#d73027"),
                              row=1, col=j + 1)
        fig.update_layout(title=f"{f:g} Hz / {c:g} %: {res.method} indices "
                                f"(error bars: {res.conf_level * 100:g} % bootstrap interval)",
                          barmode="group", height=450)
        figures.append(fig)
    intro = [f"Command: {command_line}" if command_line else "",
             f"{res.method}: N = {res.samples}, {res.n_sets} parameter sets × {len(res.points)} points × single and dual "
             f"= {2 * res.n_sets * len(res.points)} model runs.",
             "Ranges: " + "; ".join(f"{a.name} {a.low:g}…{a.high:g} (uniform)" for a in res.axes),
             ("A Sobol index is the share of the output's variance due to the parameter (S1: alone, ST: with "
              "its interactions). An interval that reaches 0 means the sample cannot tell the effect from none; "
              "raise --samples to narrow it." if res.method == "sobol" else
              "Morris μ* ranks parameters by mean absolute elementary effect (in the output's units over the "
              "range); it screens, it does not apportion variance.")]
    _write(path, _page("Sensitivity of the bias gain", [s for s in intro if s], figures))


__all__ = ["envelope_report", "sensitivity_report", "envelope_axes", "check_report", "METRICS"]
