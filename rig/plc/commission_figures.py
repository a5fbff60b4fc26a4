"""The commissioning report's figures as an engineer reads them: units from the key
names, values rounded to what they mean, nested figures as small tables, not Python dicts and
16-digit floats. One renderer for the HTML report and the command line's summary, whatever
figures a stage records."""

from __future__ import annotations

import html
import math

# key suffix -> unit shown after the value
_UNITS = (("_ms", "ms"), ("_s", "s"), ("_deg", "°"), ("_mm", "mm"), ("_pct", "%"), ("_hz", "Hz"), ("_bytes", "bytes"))


def _unit_of(key: str) -> tuple[str, str]:
    """'trip_after_heartbeat_stop_s' -> ('trip after heartbeat stop', 's')."""
    k = key.strip()
    for suffix, unit in _UNITS:
        if k.endswith(suffix):
            return k[: -len(suffix)].replace("_", " "), unit
    for word, unit in ((" s", "s"), (" mm", "mm")):  # 'homing from + end s', '+ end stop at mm (model travel)'
        if k.endswith(word):
            return k[: -len(word)].replace("_", " "), unit
        if f"{word} (" in k:
            return k.replace("_", " ").replace(f"{word} (", " ("), unit
    return k.replace("_", " "), ""


def number(v: float, key: str = "") -> str:
    """A float rounded to what it means: a ratio to the model to 3 decimals, an angle to 0.01°,
    anything else to 3 significant digits."""
    if not math.isfinite(v):
        return str(v)
    if "gain" in key or "ratio" in key:
        return f"{v:.3f}"
    if "deg" in key:
        return f"{v:.2f}"
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
        return f"{v:.3g}"
    return f"{float(f'{v:.3g}'):g}"


def value_text(v, key: str = "") -> str:
    """One figure as plain text (dicts as 'k v, k v'; a [lo, hi] window as 'lo–hi')."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return number(v, key)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        items = [value_text(x, key) for x in v]
        if len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and ("window" in key or "range" in key):
            return "–".join(items)
        return ", ".join(items)
    if isinstance(v, dict):
        unit_outside = bool(_unit_of(key)[1])  # 'write_ms': {min, median, max}: the unit once, after them
        return ", ".join(f"{_unit_of(str(k))[0] if unit_outside else label_text(k)} {value_text(x, f'{key} {k}')}"
                         for k, x in v.items())
    return str(v)


def label_text(key, parent: str = "") -> str:
    name, unit = _unit_of(str(key))
    if not unit:
        _, unit = _unit_of(parent)
    return f"{name} [{unit}]" if unit else name


def figures_html(figures: dict) -> str:
    """A stage's figures as a two-column table; a nested dict as a table in its cell."""
    if not figures:
        return ""
    rows = []
    for k, v in figures.items():
        if isinstance(v, dict) and v and all(not isinstance(x, dict) for x in v.values()):
            _, unit = _unit_of(str(k))
            inner = "".join(f"<tr><td>{html.escape(label_text(ik) if not unit else _unit_of(str(ik))[0])}</td>"
                            f"<td>{html.escape(value_text(iv, f'{k} {ik}'))}</td></tr>" for ik, iv in v.items())
            cell = f"<table>{inner}</table>"
        else:
            cell = html.escape(value_text(v, str(k)))
        rows.append(f"<tr><td>{html.escape(label_text(k))}</td><td>{cell}</td></tr>")
    return "<table class='figures'>" + "".join(rows) + "</table>"


def figures_line(figures: dict, limit: int = 10) -> str:
    """The first ``limit`` figures on one line for the terminal: 'trip after heartbeat stop 0.476 s · ...'."""
    parts = []
    for k, v in list(figures.items())[:limit]:
        name, unit = _unit_of(str(k))
        parts.append(f"{name} {value_text(v, str(k))}{' ' + unit if unit else ''}")
    more = len(figures) - limit
    return " · ".join(parts) + (f" · (+{more} in the report)" if more > 0 else "")
