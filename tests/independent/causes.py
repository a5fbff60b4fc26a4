"""The hidden causes this generator can put into a sweep, and their seeded magnitudes.

Names are the project's cause names (spec §6 and docs/model.md's wider catalogue); the truth is
reported under the project's RigParams field names so a diagnosis' intervals can be checked
against it. Each field maps to this generator's own parameter (tests/independent/physics.py's
``Physics`` attribute, or a measurement-side factor: ``gain``, ``delay``). The magnitude ranges
are this module's own choice: each effect clearly visible at 0.5 % noise, all physically plausible.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

# cause -> ((RigParams field, own parameter, sampler(rng) -> value), ...)
Sampler = Callable[[np.random.Generator], float]
CAUSES: dict[str, tuple[tuple[str, str, Sampler], ...]] = {
    "valve_dynamics": (("valve_time_constant", "tau", lambda r: r.uniform(1.0e-3, 4.0e-3)),),
    "valve_mismatch": (("valve2_gain_ratio", "g2", lambda r: r.uniform(0.70, 0.90)),),
    "overlap": (("spool_overlap", "xd", lambda r: r.uniform(3e-5, 1e-4)),),
    "leakage": (("leakage_coefficient", "Cip", lambda r: 10 ** r.uniform(math.log10(2e-12), math.log10(6e-12))),),
    "friction": (("coulomb_friction", "Fc", lambda r: r.uniform(100.0, 300.0)),),
    "supply_droop": (("pump_flow", "Qp", lambda r: r.uniform(2.0e-4, 3.5e-4)),),
    "junction_loss": (("junction_loss", "zeta", lambda r: r.uniform(0.2, 1.0)),),
    "bulk_modulus": (("bulk_modulus", "beta", lambda r: r.uniform(2.5e8, 5.0e8)),),
    "sensor_gain": (("sensor_gain", "gain", lambda r: r.uniform(0.90, 0.96) if r.random() < 0.5 else r.uniform(1.04, 1.10)),),
    "valve2_lag": (("valve2_lag", "tau2", lambda r: r.uniform(1.0e-3, 4.0e-3)),),
    "measurement_delay": (("measurement_delay", "delay", lambda r: r.uniform(0.3e-3, 1.5e-3)),),
    "external_load": (("load_stiffness", "kL", lambda r: r.uniform(1e6, 4e6)), ("load_mass", "mL", lambda r: r.uniform(5.0, 20.0))),
    "tank_pressure": (("tank_pressure", "pT", lambda r: r.uniform(3e5, 1e6)),),
    "supply_pressure": (("supply_pressure", "ps", lambda r: 6.0e6 * (r.uniform(0.92, 0.96) if r.random() < 0.5 else r.uniform(1.04, 1.08))),),
}
MEASUREMENT_SIDE = ("gain", "delay")


def cause_names() -> list[str]:
    return list(CAUSES)


def resolve(causes: dict | list | tuple, seed: int) -> dict[str, float]:
    """{RigParams field: value} for ``causes``: a list of names (magnitudes drawn from ``seed``), or
    a dict name -> None (drawn) | a number (the cause's first field) | {field: value}."""
    if isinstance(causes, (list, tuple)):
        causes = {name: None for name in causes}
    rng = np.random.default_rng([seed, 7])
    out: dict[str, float] = {}
    for name, given in causes.items():
        if name not in CAUSES:
            raise ValueError(f"unknown cause {name!r}; known: {', '.join(CAUSES)}")
        entries = CAUSES[name]
        for i, (fld, _own, sampler) in enumerate(entries):
            drawn = float(sampler(rng))  # always draw, so a seed gives the same values whatever is given
            if given is None:
                out[fld] = drawn
            elif isinstance(given, dict):
                out[fld] = float(given.get(fld, drawn))
            elif i == 0:
                out[fld] = float(given)
            else:
                out[fld] = drawn
    return out


def own_parameters(effects: dict[str, float]) -> dict[str, float]:
    """RigParams fields -> this generator's parameter names."""
    table = {fld: own for entries in CAUSES.values() for fld, own, _ in entries}
    return {table[k]: v for k, v in effects.items()}
