"""Hidden-effect cases for the diagnosis: the truth, how the sweep is made, what must come out.

Shared by tests/integration/test_diagnose_hidden.py (a small grid, in ``make test``) and
``python -m bench diagnose --rates`` (every case over several seeds, the
paper's grid). Each case hides its effects in a sweep measured on the emulated
PLC + rig + VIBXPERT over S7 (tests/sweep_factory.py) at seeded random
magnitudes the diagnosis is not told.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from tests.sweep_factory import all_causes, bad_run, chain_bias, draw_effects, emulator_sweep, extra_noise, grid, sensor_resonance

# A small grid for CI: 4 frequencies (leave-one-out needs 3), 2 commands, both modes.
SMALL_GRID = dict(frequencies=(8, 20, 35, 50), commands=(30, 100))
BAD_RUN_INDEX = 5  # 20 Hz, 30 %, dual on SMALL_GRID: an interior frequency


@dataclass(frozen=True)
class Case:
    name: str
    causes: tuple[str, ...] = ()
    hook: str | None = None  # "resonance" | "bad_run" | "noise3"
    expect: str = "named"  # "named" | "not_explained" | "outlier" | "agrees"
    tags: tuple[str, ...] = field(default_factory=tuple)
    bias: tuple[float, float] | None = None  # a chain bias the diagnosis is not told: (gain, delay_s)


PAIRS = [
    ("valve_mismatch", "friction"),
    ("valve_dynamics", "friction"),
    ("junction_loss", "leakage"),
    ("measurement_delay", "valve_mismatch"),
    ("sensor_gain", "valve_dynamics"),
    ("overlap", "valve2_lag"),
]
TRIPLES = [
    ("valve_mismatch", "friction", "measurement_delay"),
    ("junction_loss", "valve_dynamics", "sensor_gain"),
]


# Pairs under a chain bias near its limit (0.45 %, 20 us: 3x the chain's constants) that a
# flat-gain cause (tank_pressure, supply_pressure, sensor_gain) can mimic once the other causes
# re-adjust around it. The first is the draw that once came out `explained` with tank_pressure
# as a third cause (docs/diagnosis.md §8: measurement_delay + valve_mismatch, seed 3, chain gain
# -0.42 %, delay +15 us); the second the same kind of bias, of the other sign, under another pair.
BIASED_PAIRS = [
    (("measurement_delay", "valve_mismatch"), (0.9958, 15e-6)),
    (("valve_mismatch", "friction"), (1.0042, -15e-6)),
]


def all_cases() -> list[Case]:
    out = [Case(f"single_{c}", (c,)) for c in all_causes()]
    out += [Case("pair_" + "+".join(p), p) for p in PAIRS]
    out += [Case("triple_" + "+".join(t), t) for t in TRIPLES]
    out += [Case("bias_pair_" + "+".join(p), p, bias=b) for p, b in BIASED_PAIRS]
    out += [Case("outside_sensor_resonance", (), "resonance", "not_explained"),
            Case("bad_run", (), "bad_run", "outlier"),
            Case("agrees_at_3pct_noise", (), "noise3", "agrees")]
    return out


# The cases ``make test`` runs: 5 single causes, every pair and triple, the three special cases
# (3-20 s of CPU each on a quiet machine); the others are marked `slow`, and `make test` runs them too.
CI_CASES = ["single_external_load", "single_measurement_delay", "single_tank_pressure", "single_supply_pressure",
            "single_junction_loss",
            *("pair_" + "+".join(p) for p in PAIRS), *("triple_" + "+".join(t) for t in TRIPLES),
            "bias_pair_measurement_delay+valve_mismatch",
            "outside_sensor_resonance", "bad_run", "agrees_at_3pct_noise"]


def case_seed(case: Case, seed: int) -> int:
    return seed * 1000 + sum(ord(ch) for ch in case.name)


def make_case_sweep(case: Case, folder: Path, seed: int, points=None) -> tuple[Path, dict]:
    """Measure the case's sweep on the emulator; returns (folder, hidden effects)."""
    s = case_seed(case, seed)
    effects = draw_effects(case.causes, s)
    hook = {"resonance": lambda: sensor_resonance(150.0, 0.05), "bad_run": lambda: bad_run(BAD_RUN_INDEX, 0.94),
            "noise3": lambda: extra_noise(0.03, s), None: lambda: None}[case.hook]()
    if case.bias is not None:
        hook = chain_bias(*case.bias, then=hook)
    emulator_sweep(folder, effects, s, points=points or grid(**SMALL_GRID), record_hook=hook)
    return folder, effects


def check(case: Case, d: dict, effects: dict) -> list[str]:
    """What is wrong with diagnosis ``d`` (the JSON) of ``case``; [] when right."""
    problems = []
    named = [c["cause"] for c in d["causes"]]
    if case.expect == "named":
        if d["verdict"] not in ("explained", "partly_explained"):
            problems.append(f"verdict {d['verdict']}")
        want = set(case.causes)
        sets = [set(named)] + [{c["cause"] for c in a["causes"]} for a in d["ambiguous"]]
        if want not in sets:
            problems.append(f"named {named} (ambiguous: {[sorted(x) for x in sets[1:]]}), hidden {sorted(want)}")
        else:
            entries = d["causes"] if set(named) == want else next(a["causes"] for a in d["ambiguous"] if {c["cause"] for c in a["causes"]} == want)
            for c in entries:
                for fld, (lo, hi) in c["interval"].items():
                    v = effects[fld]
                    if not (lo is not None and hi is not None and lo <= v <= hi):
                        problems.append(f"{fld} = {v:.6g} outside [{lo}, {hi}] (fitted {c['parameters'][fld]:.6g})")
    elif case.expect == "not_explained":
        if d["verdict"] in ("explained", "agrees"):
            problems.append(f"verdict {d['verdict']} for an effect outside the catalogue (causes {named})")
    elif case.expect == "outlier":
        names = [Path(o["file"]).name for o in d["outliers"]]
        if len(d["outliers"]) != 1 or not names[0].startswith(f"{BAD_RUN_INDEX + 1:04d}_"):
            problems.append(f"outliers {names}, expected run {BAD_RUN_INDEX + 1}")
        if named:
            problems.append(f"the bad run was bent into causes {named}")
    elif case.expect == "agrees":
        if d["verdict"] != "agrees" or named:
            problems.append(f"verdict {d['verdict']}, causes {named}")
    return problems


def describe(d: dict) -> str:
    lines = [f"verdict {d['verdict']}: {d['decision']['rule']}"]
    for c in d["causes"]:
        lines.append(f"  cause {c['cause']} {c['parameters']} {c['interval']}")
    for a in d["ambiguous"]:
        lines.append(f"  ambiguous {[c['cause'] for c in a['causes']]}")
    for o in d["outliers"]:
        lines.append(f"  outlier {o['file']}")
    for s in d.get("search", []):
        lines.append(f"  step {s}")
    return "\n".join(lines)


__all__ = ["Case", "all_cases", "CI_CASES", "make_case_sweep", "check", "describe", "math"]
