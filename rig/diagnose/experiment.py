"""What to measure next when explanations are ambiguous.

Each ambiguous explanation is simulated, at its fitted values, on a grid of
sweep points the rig can run (``FREQUENCIES`` x ``COMMANDS`` x both modes);
the points where the explanations' predictions differ most, in units of the
chain's accuracy (residuals.py), are proposed: up to 3, at distinct
(frequency, command), each with its valves and the predicted difference.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rig.model.params import RigParams
from rig.model.simulate import run_spec
from rig.diagnose.executor import run_batch, substeps_for
from rig.diagnose.residuals import residual
from rig.diagnose.signatures import run_discrepancy

FREQUENCIES = (2, 3, 5, 7, 10, 15, 20, 30, 40, 50, 60, 80)
COMMANDS = (10, 20, 40, 60, 80, 100)
MODES = ("single", "dual")
MAX_POINTS = 3


def _label(assign: dict, names) -> str:
    return "+".join(names) + " (" + ", ".join(f"{k}={v:.4g}" for k, v in assign.items()) + ")"


def propose(params: RigParams, explanations: Sequence[tuple[Sequence[str], dict]], measured: set | None = None,
            periods: int = 8) -> list[dict]:
    """``explanations``: (cause names, {field: value}) pairs; returns the next_experiment list."""
    if len(explanations) < 2:
        return []
    grid = [(f, c, m) for f in FREQUENCIES for c in COMMANDS for m in MODES]
    preds = []
    for _names, assign in explanations:
        try:
            p = params.with_updates(**assign)
        except Exception:  # noqa: BLE001 - an explanation the model rejects predicts nothing
            preds.append(None)
            continue
        specs = [run_spec(p, f, c, m, periods) for f, c, m in grid]
        preds.append(run_batch(specs, substeps_for(p)))
    scores: dict[tuple, tuple[float, str, dict]] = {}
    for gi, (f, c, m) in enumerate(grid):
        best = (0.0, None)
        for a in range(len(explanations)):
            for b in range(a + 1, len(explanations)):
                if preds[a] is None or preds[b] is None:
                    continue
                ha, hb = preds[a][gi], preds[b][gi]
                if isinstance(ha, Exception) or isinstance(hb, Exception):
                    continue
                r = residual(ha, hb)
                s = float(np.sqrt(np.sum(r**2)))
                if s > best[0]:
                    best = (s, (a, b, ha, hb))
        if best[1] is None:
            continue
        key = (f, c)
        if key not in scores or best[0] > scores[key][0]:
            scores[key] = (best[0], m, best[1])
    chosen = sorted(scores.items(), key=lambda kv: -kv[1][0])[:MAX_POINTS]
    out = []
    for (f, c), (s, m, (a, b, ha, hb)) in chosen:
        if not math.isfinite(s) or s <= 0:
            continue
        d = run_discrepancy(ha, hb)
        na, nb = explanations[a][0], explanations[b][0]
        out.append({
            "frequency_hz": float(f), "command_pct": float(c), "valves": m,
            "difference_units": s,
            "why": (f"{'+'.join(na)} and {'+'.join(nb)} predict amplitudes {d['amplitude_pct']:+.2f} % and phases "
                    f"{d['phase_deg']:+.2f}° apart here ({s:.1f} units of the chain's accuracy)"
                    + (" — a point the sweep has not measured" if measured is not None and (float(f), float(c)) not in measured else "")),
        })
    return out


# Extra readings that tell explanations apart without a run: each names a
# quantity one instrument reads directly, the instrument and its accuracy (relative, of the
# reading). A supply-pressure gauge of class 1.0 reads p_s to 1 %; a hand-held vibration
# calibrator checks the sensor's sensitivity to 1 %; a gauge on the return line reads the tank
# pressure to 1 % of its range (taken as 1 % of the configured value, at least 0.1 bar).
READINGS = {
    "supply_pressure": ("read the supply pressure on a gauge (class 1.0)", 0.01, 0.0),
    "sensor_gain": ("check the sensor's sensitivity with a hand-held vibration calibrator", 0.01, 0.0),
    "tank_pressure": ("read the tank (return) pressure on a gauge", 0.01, 1e4),
}


def readings(params: RigParams, explanations: Sequence[tuple[Sequence[str], dict, float]]) -> list[dict]:
    """Readings that separate the explanations: ``explanations`` are (cause names, {field: value},
    probability); for each reading, the values the leading explanations imply (their fitted value,
    or the configured one where the set does not hold that cause), and how far apart, in units of
    the instrument's accuracy. Best first; only readings that separate by more than 2 units."""
    out = []
    for fld, (words, rel, absolute) in READINGS.items():
        base = getattr(params, fld, None)
        if base is None:
            continue
        acc = max(rel * abs(float(base)), absolute)
        vals = [(names, float(assign.get(fld, base)), p) for names, assign, p in explanations]
        best = (0.0, None)
        for a in range(len(vals)):
            for b in range(a + 1, len(vals)):
                s = abs(vals[a][1] - vals[b][1]) / acc
                if s > best[0]:
                    best = (s, (vals[a], vals[b]))
        if best[1] is None or best[0] <= 2.0:
            continue
        (na, va, pa), (nb, vb, pb) = best[1]
        out.append({"reading": fld, "instrument": words, "accuracy": acc, "difference_units": best[0],
                    "predicted": [{"causes": list(n), "value": v, "probability": p} for n, v, p in vals],
                    "why": (f"{words}: {'+'.join(na) or 'the baseline'} (probability {pa:.2g}) implies {va:.4g}, "
                            f"{'+'.join(nb) or 'the baseline'} (probability {pb:.2g}) {vb:.4g}: {best[0]:.0f}x the instrument's "
                            f"accuracy ({acc:.3g}) apart")})
    return sorted(out, key=lambda r: -r["difference_units"])
