"""What an extension does to the measured harmonics: ``python -m rig.model.signatures``.

Prints, for each ``FIELD=VALUE`` (names or symbols, as ``rig emulator --effect``),
harmonic 1 (and the amplitude of harmonics 2 and 3) of the model with that change
over the baseline, at 5 and 50 Hz, 20 and 100 %, single and dual. This is where
the signatures and look-alike pairs quoted in docs/model.md come from, e.g.

    python -m rig.model.signatures tau_m=2e-4 tau=2e-4 g_s=1.025 p_s=6.3e6 p_T=5.5e5

``--convergence`` prints instead, for each change, the substeps that
rig.model.numerics.substeps_for chooses and the worst harmonic-1 difference from
a run with 4x the substeps (the accuracy figures of docs/model.md).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from rig.model.numerics import substeps_for
from rig.model.params import canonical_name, load_params
from rig.model.simulate import run_spec, simulate_batch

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
    """(substeps, worst relative amplitude difference, worst phase difference in deg) against factor x finer."""
    n = substeps_for(p)
    _, specs = _runs(p)
    a, b = simulate_batch(specs, substeps=n), simulate_batch(specs, substeps=factor * n)
    r = np.array([x.coeffs[0] / y.coeffs[0] for x, y in zip(a, b)])
    return n, float(np.max(np.abs(np.abs(r) - 1))), float(np.max(np.abs(np.degrees(np.angle(r)))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rig.model.signatures", description=__doc__.split("\n\n")[0])
    ap.add_argument("changes", nargs="+", metavar="FIELD=VALUE[,FIELD=VALUE]")
    ap.add_argument("--convergence", action="store_true", help="substeps and their accuracy instead")
    args = ap.parse_args(argv)
    base = load_params()
    for text in args.changes:
        changes = {}
        for part in text.split(","):
            name, _, value = part.partition("=")
            changes[canonical_name(name)] = float(value)
        p = base.with_updates(**changes)
        if args.convergence:
            n, amp, ph = convergence(p)
            print(f"{text}: {n} substeps, harmonic 1 within {100 * amp:.1e} % and {ph:.1e} deg of {4 * n}")
        else:
            print(text)
            print("\n".join(signature(base, p)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
