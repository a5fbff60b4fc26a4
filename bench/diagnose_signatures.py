"""The signature tables of docs/diagnosis.md §6: what each cause of the catalogue does to a sweep.

``python -m bench.diagnose_signatures [CAUSE ...] [--out FILE.md]``

For each cause (default: the whole catalogue of rig/diagnose/causes.py, at the
mid-range magnitude in ``MAGNITUDES`` below) the model with that change is
simulated on the paper's grid (6 frequencies x 3 commands x both modes) and
compared with the baseline, model against model (no noise), through the
diagnosis' own signature table (rig/diagnose/signatures.py): amplitude ratio
- 1 and phase difference of harmonic 1 per run, the range of the peak bias
gain change and of the THD change, and the plain-words description the
diagnosis gives. Prints Markdown.
"""

from __future__ import annotations

import argparse
import math
import sys

from rig.diagnose.causes import catalogue
from rig.diagnose.executor import run_batch, substeps_for
from rig.diagnose.residuals import MeasuredRun
from rig.diagnose.signatures import signature_table
from rig.model import load_params
from rig.model.simulate import run_spec

FREQUENCIES = (5, 10, 20, 30, 40, 50)
COMMANDS = (20, 60, 100)
MODES = ("single", "dual")

# cause -> ({field: value}, title). Mid-range of the magnitudes the tests hide (tests/sweep_factory.py).
MAGNITUDES = {
    "valve_dynamics": ({"valve_time_constant": 2e-3}, "tau = 2 ms"),
    "valve_mismatch": ({"valve2_gain_ratio": 0.8}, "g2 = 0.8"),
    "overlap": ({"spool_overlap": 5e-5}, "x_d = 0.05 mm"),
    "leakage": ({"leakage_coefficient": 4e-12}, "C_ip = 4e-12"),
    "friction": ({"coulomb_friction": 200.0}, "F_c = 200 N"),
    "supply_droop": ({"pump_flow": 2.75e-4}, "Q_p = 2.75e-4 m³/s"),
    "junction_loss": ({"junction_loss": 0.5}, "zeta = 0.5"),
    "bulk_modulus": ({"bulk_modulus": 3.5e8}, "beta_e = 3.5e8 Pa"),
    "sensor_gain": ({"sensor_gain": 0.93}, "g_s = 0.93"),
    "valve2_lag": ({"valve2_lag": 2e-3}, "tau_2 = 2 ms"),
    "measurement_delay": ({"measurement_delay": 1e-3}, "tau_m = 1 ms"),
    "external_load": ({"load_stiffness": 2e6, "load_mass": 10.0}, "k_L = 2e6 N/m, m_L = 10 kg"),
    "external_load/stiffness": ({"load_stiffness": 2e6}, "k_L = 2e6 N/m, m_L = 0"),
    "external_load/mass": ({"load_mass": 20.0}, "k_L = 0, m_L = 20 kg"),
    "tank_pressure": ({"tank_pressure": 5e5}, "p_T = 0.5 MPa"),
    "supply_pressure": ({"supply_pressure": 6.3e6}, "p_s = 6.3 MPa, +5 %"),
}


def _simulate(params, grid):
    specs = [run_spec(params, f, c, m) for f, c, m in grid]
    return run_batch(specs, substeps_for(params))


def _fmt_range(values, fmt: str) -> str:
    vals = [v for v in values if math.isfinite(v)]
    return f"{format(min(vals), fmt)} … {format(max(vals), fmt)}" if vals else "n/a"


def table(name: str, base, base_h, grid) -> str:
    changes, title = MAGNITUDES[name]
    p = base.with_updates(**changes)
    got = _simulate(p, grid)
    runs = [MeasuredRun(f, c, m, 8, h) for (f, c, m), h in zip(grid, got)]
    sig = signature_table(runs, base_h)
    cell = {(r["valves"], r["command_pct"], r["frequency_hz"]): r for r in sig["runs"]}
    lines = [f"#### `{name}` ({title})", "",
             "| valves | command | " + " | ".join(f"{f:g} Hz" for f in FREQUENCIES) + " |",
             "|---|---|" + "---|" * len(FREQUENCIES)]
    for m in MODES:
        for c in COMMANDS:
            row = [cell[(m, c, f)] for f in FREQUENCIES]
            lines.append(f"| {m} | {c:g} % | " + " | ".join(f"{r['amplitude_pct']:+.2f} % / {r['phase_deg']:+.2f}°" for r in row) + " |")
    # the change of peak bias gain caused by the cause: measured (changed) minus model (baseline)
    pbg = [pt["peak_bias_gain_diff"] for pt in sig["points"]]
    thd = [r["thd_change_pct"] for r in sig["runs"]]
    lines += ["", f"Peak bias gain change: {_fmt_range(pbg, '+.4f')}. THD change: {_fmt_range(thd, '+.2f')} pp.",
              "Described as: " + "; ".join(sig["description"]) + ".", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.diagnose_signatures", description=__doc__.split("\n\n")[0])
    ap.add_argument("causes", nargs="*", help=f"default: all of {', '.join(MAGNITUDES)}")
    ap.add_argument("--out", default=None, help="write the Markdown here instead of stdout")
    a = ap.parse_args(argv)
    base = load_params()
    known = {c.name for c in catalogue(base)}
    names = a.causes or [n for n in MAGNITUDES if n.split("/")[0] in known]
    bad = [n for n in names if n not in MAGNITUDES]
    if bad:
        print(f"unknown cause(s) {', '.join(bad)}; known: {', '.join(MAGNITUDES)}", file=sys.stderr)
        return 2
    grid = [(f, c, m) for f in FREQUENCIES for c in COMMANDS for m in MODES]
    base_h = _simulate(base, grid)
    text = "\n".join(table(n, base, base_h, grid) for n in names)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
