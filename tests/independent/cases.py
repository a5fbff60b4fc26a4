"""Hidden-effect cases on the independent generator, for ``python -m bench.diagnose_rates --source independent``.

Each case is a truth (causes, a measurement chain, the record's quantity) and what a right
diagnosis says: ``named`` (exactly the hidden causes, with intervals holding the truth),
``agrees`` (the baseline, nothing named) or ``not_explained`` (not `explained`, not `agrees`).
``diagnose_overrides``: RigParams the diagnosis is given because they are the rig's known
hardware, not a hidden cause (the SM332's conversion time when the chain has a D/A module).
Checked with tests/diagnose_cases.check, the same rules as the emulator's cases.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tests.independent.causes import cause_names
from tests.independent.sweep import grid, make_sweep

QUANTITIES = ("acceleration", "velocity", "displacement")
SMALL_GRID = dict(frequencies=(8, 20, 35, 50), commands=(30, 100))
DAC = {"conversion_time": 8e-4, "channels": 2}  # the rig's SM332 (docs/model.md); phase free-running, drawn per run
DAC_KNOWN = {"output_conversion_time": 8e-4, "output_channels": 2}


@dataclass(frozen=True)
class ICase:
    name: str
    causes: tuple[str, ...] = ()
    quantity: str = "acceleration"
    chain: dict = field(default_factory=dict)
    expect: str = "named"
    kind: str = "single"  # single | pair | triple | chain
    diagnose_overrides: dict = field(default_factory=dict)


PAIRS = [
    ("valve_mismatch", "friction"),
    ("junction_loss", "leakage"),
    ("measurement_delay", "valve_mismatch"),
    ("sensor_gain", "valve_dynamics"),
    ("overlap", "valve2_lag"),
    ("external_load", "supply_droop"),
    ("tank_pressure", "bulk_modulus"),
]
TRIPLES = [
    ("valve_mismatch", "friction", "measurement_delay"),
    ("junction_loss", "valve_dynamics", "sensor_gain"),
    ("supply_pressure", "valve2_lag", "leakage"),
]


def chain_cases() -> list[ICase]:
    hum = {"relative": 0.01, "frequency": 50.0, "harmonics": (1.0, 0.0, 0.3)}
    return [
        ICase("chain_dac_none", (), chain={"dac": DAC}, expect="agrees", kind="chain", diagnose_overrides=DAC_KNOWN),
        ICase("chain_dac_junction_loss", ("junction_loss",), chain={"dac": DAC}, kind="chain", diagnose_overrides=DAC_KNOWN),
        ICase("chain_hum_valve_mismatch", ("valve_mismatch",), chain={"hum": hum}, kind="chain"),
        # issue 27, class 2: a real junction loss with 50 Hz hum on the fundamental of the 50 Hz runs
        ICase("chain_hum_junction_loss", ("junction_loss",), chain={"hum": hum}, kind="chain"),
        # hum within the chain's accuracy (0.3 % of the run's std: <= 0.2 % of harmonic 1 in the 50 Hz
        # runs, where it lands on the drive) must give `agrees`; 2 % (1.4 % there) must not be `explained`
        ICase("chain_hum_small_none", (), chain={"hum": {**hum, "relative": 0.003}}, expect="agrees", kind="chain"),
        ICase("chain_hum_large_none", (), chain={"hum": {**hum, "relative": 0.02}}, expect="not_explained", kind="chain"),
        ICase("chain_creep_friction", ("friction",), "displacement",
              chain={"creep": {"rate": 5e-5, "settle": 2e-5, "tau": 0.1}}, kind="chain"),
        ICase("chain_clock_leakage", ("leakage",), chain={"clock_ppm": 50.0}, kind="chain"),
        ICase("chain_resonance_3khz_none", (), chain={"resonance": {"frequency": 3000.0, "damping": 0.05}},
              expect="agrees", kind="chain"),
        ICase("chain_resonance_150hz", (), chain={"resonance": {"frequency": 150.0, "damping": 0.05}},
              expect="not_explained", kind="chain"),
        ICase("chain_all_valve_dynamics", ("valve_dynamics",), "velocity",
              chain={"dac": DAC, "hum": hum, "clock_ppm": -30.0, "resonance": {"frequency": 3000.0, "damping": 0.05}},
              kind="chain", diagnose_overrides=DAC_KNOWN),
    ]


def all_cases(size: str = "full") -> list[ICase]:
    """``full``: every cause on every quantity, every pair and triple, every chain case. ``small``:
    each cause once (the quantity rotating), two pairs, one triple, four chain cases."""
    names = cause_names()
    if size == "small":
        singles = [ICase(f"single_{c}_{QUANTITIES[i % 3]}", (c,), QUANTITIES[i % 3]) for i, c in enumerate(names)]
        pairs = [ICase("pair_" + "+".join(p), p, QUANTITIES[i % 3], kind="pair") for i, p in enumerate(PAIRS[:2])]
        triples = [ICase("triple_" + "+".join(t), t, kind="triple") for t in TRIPLES[:1]]
        chains = [c for c in chain_cases() if c.name in ("chain_dac_junction_loss", "chain_hum_valve_mismatch",
                                                         "chain_creep_friction", "chain_resonance_150hz")]
    else:
        singles = [ICase(f"single_{c}_{q}", (c,), q) for c in names for q in QUANTITIES]
        pairs = [ICase("pair_" + "+".join(p), p, QUANTITIES[i % 3], kind="pair") for i, p in enumerate(PAIRS)]
        triples = [ICase("triple_" + "+".join(t), t, QUANTITIES[i % 3], kind="triple") for i, t in enumerate(TRIPLES)]
        chains = chain_cases()
    return [*pairs, *triples, *chains, *singles]


def case_seed(case: ICase, seed: int) -> int:
    return seed * 1000 + sum(ord(ch) for ch in case.name)


def make_case_sweep(case: ICase, folder: Path, seed: int, points=None) -> dict:
    """Write the case's sweep; returns the truth (make_sweep's)."""
    return make_sweep(folder, causes=list(case.causes), chain=case.chain, quantity=case.quantity,
                      grid=points or grid(**SMALL_GRID), seed=case_seed(case, seed))
