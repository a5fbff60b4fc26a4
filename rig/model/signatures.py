"""What an extension does to the measured harmonics: ``python -m rig.model.signatures``.

Prints, for each ``FIELD=VALUE`` (names or symbols, as ``rig emulator --effect``),
harmonic 1 (and the amplitude of harmonics 2 and 3) of the model with that change
over the baseline, at 5 and 50 Hz, 20 and 100 %, single and dual. This is where
the signatures and look-alike pairs quoted in docs/model.md come from, e.g.

    python -m rig.model.signatures tau_m=2e-4 tau=2e-4 g_s=1.025 p_s=6.3e6 p_T=5.5e5

``--convergence`` prints instead, for each change, the substeps that
rig.model.numerics.substeps_for chooses and the worst harmonic-1 difference from
a run with 4x the substeps (the accuracy figures of docs/model.md).
``--corners`` does that for every corner of every parameter range (``CORNERS``)
and prints the Markdown table of docs/model.md, "Convergence at the corners".
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from rig.model.numerics import substeps_for
from rig.model.params import canonical_name, load_params
from rig.model.metrics import analysis_window, fit_harmonics
from rig.model.simulate import run_spec, simulate_batch, simulate_table
from rig.model.table import command_table

POINTS = [(5, 20), (5, 100), (50, 20), (50, 100)]
MODES = ("single", "dual")


def _runs(p):
    keys = [(f, c, m) for f, c in POINTS for m in MODES]
    return keys, [run_spec(p, f, c, m) for f, c, m in keys]


def signature(base, changed) -> list[str]:
    keys, specs = _runs(base)
    _, specs2 = _runs(changed)
    ref, got = simulate_batch(specs), simulate_batch(specs2)
    lines = []
    for (f, c, m), a, b in zip(keys, got, ref):
        r = a.coeffs[0] / b.coeffs[0]
        r2, r3 = (a.amplitude(k) / b.amplitude(k) - 1 for k in (2, 3))
        lines.append(f"  {f:>3g} Hz {c:>3g} % {m:<6}  h1 {100 * (abs(r) - 1):+7.3f} % {math.degrees(np.angle(r)):+8.3f} deg"
                     f"   h2 {100 * r2:+7.2f} %  h3 {100 * r3:+7.2f} %")
    return lines


def convergence(p, factor: int = 4) -> tuple[int, float, float]:
    """(substeps, worst relative amplitude difference, worst phase difference in deg) of harmonic 1
    against ``factor`` x finer, both fitted on the coarse run's time grid: the integrator's error.

    (Fitted each on its own grid, as simulate_batch does, the two also differ by how the fit's
    sum samples the open-loop drift, first order in the step; that is ``fit_grid_effect``.)"""
    n = substeps_for(p)
    worst_a = worst_p = 0.0
    for f, c, m in _keys():
        tab = command_table(f, c, p.plc_period)
        window = analysis_window(tab.frequency_hz, tab.run_samples() * p.plc_period)
        a = simulate_table(p, tab, m, substeps=n)
        b = simulate_table(p, tab, m, substeps=factor * n)
        ha = fit_harmonics(a.t, a.x, tab.frequency_hz, window).coeffs[0]
        hb = fit_harmonics(b.t[::factor], b.x[::factor], tab.frequency_hz, window).coeffs[0]
        if abs(hb) < 1e-12:
            continue  # the valves never open (an overlap beyond the command): nothing to compare
        r = ha / hb
        worst_a = max(worst_a, abs(abs(r) - 1))
        worst_p = max(worst_p, abs(math.degrees(np.angle(r))))
    return n, worst_a, worst_p


def fit_grid_effect(p, factor: int = 4) -> float:
    """Worst relative harmonic-1 amplitude difference of simulate_batch at substeps_for(p) and at
    ``factor`` x, each fitted on its own grid (the numbers the product reports)."""
    n = substeps_for(p)
    _, specs = _runs(p)
    a, b = simulate_batch(specs, substeps=n), simulate_batch(specs, substeps=factor * n)
    r = [x.coeffs[0] / y.coeffs[0] for x, y in zip(a, b) if abs(y.coeffs[0]) >= 1e-12]
    return float(max((abs(abs(v) - 1) for v in r), default=0.0))


def _keys():
    return [(f, c, m) for f, c in POINTS for m in MODES]


# One corner per end of each physical parameter's valid range (params.RigParams), the
# ends that make the system stiffest taken together, and the two runs of the tee's study.
# sensor_gain and measurement_delay act on the record only, not on the integration.
CORNERS = [
    "g_s=1", "tau=1e-5", "tau=0.05", "tau_2=1e-5", "tau_2=0.05", "g2=0.2", "g2=1.02", "x_d=5e-4",
    "C_ip=1e-9", "F_c=5e3", "Q_p=5e-5", "Q_p=5e-5,V_a=0.01,p_0=3e6", "zeta=10", "zeta_d=10", "alpha=0.3",
    "beta_e=1e7", "beta_e=3e9", "k_L=1e8", "m_L=1e3", "p_T=5.7e6", "p_s=4e7", "p_s=1e6",
    "beta_e=3e9,k_L=1e8", "beta_e=3e9,k_L=2e7", "beta_e=3e9,Q_p=5e-5", "beta_e=3e9,C_ip=1e-9",
    "beta_e=3e9,k_L=1e8,m_L=0,F_c=5e3,tau=1e-5", "beta_e=1e7,m_L=1e3,k_L=1e8", "k_L=3e6", "cavitation_clip=1,k_L=3e6",
]


def _parse(base, text):
    changes = {}
    for part in text.split(","):
        name, _, value = part.partition("=")
        changes[canonical_name(name)] = float(value)
    return base.with_updates(**changes)


def corners_table(base, corners=CORNERS, factor: int = 4) -> list[str]:
    """Markdown rows: corner, substeps, worst h1 amplitude and phase difference from factor x, cavitated runs."""
    from rig.errors import SimulationError

    rows = ["| corner | substeps | h1 amplitude vs 4x [%] | h1 phase vs 4x [deg] | as reported (own grids) [%] "
            "| runs that cavitated | within 0.01 % |",
            "|---|---|---|---|---|---|---|"]
    print("\n".join(rows), flush=True)
    for text in corners:
        p = _parse(base, text)
        try:
            n, amp, ph = convergence(p, factor)
            grid = fit_grid_effect(p, factor)
            _, specs = _runs(p)
            cav = sum(h.cavitated for h in simulate_batch(specs, substeps=n))
            ok = "yes" if amp <= 1e-4 and ph <= 0.01 else "**no**"
            rows.append(f"| `{text}` | {n} | {100 * amp:.1e} | {ph:.1e} | {100 * grid:.1e} | {cav}/{len(specs)} | {ok} |")
        except SimulationError as err:
            rows.append(f"| `{text}` | – | – | – | – | – | not a result: {str(err).split(':')[0]} |")
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rig.model.signatures", description=__doc__.split("\n\n")[0])
    ap.add_argument("changes", nargs="*", metavar="FIELD=VALUE[,FIELD=VALUE]")
    ap.add_argument("--convergence", action="store_true", help="substeps and their accuracy instead")
    ap.add_argument("--corners", action="store_true", help="the convergence table at every range corner")
    args = ap.parse_args(argv)
    base = load_params()
    if args.corners:
        corners_table(base, args.changes or CORNERS)
        return 0
    for text in args.changes:
        p = _parse(base, text)
        if args.convergence:
            n, amp, ph = convergence(p)
            print(f"{text}: {n} substeps, harmonic 1 within {100 * amp:.1e} % and {ph:.1e} deg of {4 * n}")
        else:
            print(text)
            print("\n".join(signature(base, p)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
