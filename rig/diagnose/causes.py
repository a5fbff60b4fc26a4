"""The extension catalogue as the diagnosis sees it: each cause has one or two parameters.

Each parameter names one ``RigParams`` field, its SI unit, the null value at
which the model is exactly the baseline, and the search range. A parameter
whose plausible values span decades is fitted on a log scale: ``log`` is
z = log10(value); ``log1p`` is z = log10(1 + value/ref), linear below ``ref``
and logarithmic above, so that a null of 0 is inside the range; ``lin`` is
z = value. The fit works in the coordinate ``z``.

The first parameter of a cause is its primary one: the screening grid runs
over it with the others at their null values; the joint fit then moves all.
Causes whose field the model does not have (an older rig/model) are left out.
The ranges are the physically plausible span of each effect, deliberately
wider than any magnitude used in the tests (docs/diagnosis.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from rig.errors import ConfigError
from rig.model.params import RigParams

try:
    from rig.model.params import MIN_SPOOL_LAG as _MIN_LAG
except ImportError:  # an older rig/model
    _MIN_LAG = 2.5e-5


@dataclass(frozen=True)
class Param:
    field: str  # RigParams field
    symbol: str
    unit: str
    low: float  # search range [low, high] in SI units
    high: float
    scale: str  # "lin" | "log" | "log1p"
    null: float  # value at which the model is the baseline (may be outside the range)
    ref: float = 1.0  # for "log1p"
    min_positive: float = 0.0  # smallest non-null value the fixed-step integrator runs accurately

    def to_z(self, value: float) -> float:
        if self.scale == "log":
            return math.log10(value)
        if self.scale == "log1p":
            return math.log10(1.0 + value / self.ref)
        return float(value)

    def from_z(self, z: float) -> float:
        if self.scale == "log":
            return 10.0**z
        if self.scale == "log1p":
            return max(0.0, self.ref * (10.0**z - 1.0))
        return float(z)

    def snap(self, z: float) -> float:
        """Keep z off values between the null and ``min_positive`` that the integrator cannot run."""
        v = self.from_z(z)
        if self.min_positive > 0 and 0 < v < self.min_positive:
            return self.to_z(0.0) if v < self.min_positive / 2 else self.to_z(self.min_positive)
        return z

    @property
    def z_bounds(self) -> tuple[float, float]:
        return self.to_z(self.low), self.to_z(self.high)

    def clip(self, z: float) -> float:
        lo, hi = self.z_bounds
        return self.snap(min(max(z, lo), hi))

    def null_z(self) -> float | None:
        """The null value in z, or None if it lies outside the search range."""
        if not math.isfinite(self.null) or (self.scale == "log" and self.null <= 0):
            return None
        z = self.to_z(self.null)
        lo, hi = self.z_bounds
        return z if lo - 1e-12 <= z <= hi + 1e-12 else None

    def start_z(self) -> float:
        """Where a fit of this parameter starts when nothing better is known: the null, else mid-range."""
        nz = self.null_z()
        if nz is not None:
            return nz
        lo, hi = self.z_bounds
        return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Cause:
    name: str  # part of the interface (JSON, CLI --cause)
    params: tuple[Param, ...]
    physics: str
    words: str  # what it means, in an engineer's words

    @property
    def primary(self) -> Param:
        return self.params[0]

    @property
    def fields(self) -> list[str]:
        return [p.field for p in self.params]

    # one-parameter compatibility (old JSON keys)
    @property
    def field(self) -> str:
        return self.primary.field


def _clip_to_valid(c: Cause, p: RigParams) -> Cause:
    """Shrink each upper bound until the model accepts it (e.g. g2 is limited by C_d W x_v < A_p)."""
    out = []
    for q in c.params:
        high = q.high
        for _ in range(200):
            try:
                p.with_updates(**{q.field: high})
                break
            except ConfigError:
                high = high * 0.995
        else:  # pragma: no cover - would mean a broken parameter set
            raise ConfigError(f"no valid value of {q.field} in [{q.low:g}, {q.high:g}]")
        out.append(q if high == q.high else replace(q, high=high))
    return replace(c, params=tuple(out))


def catalogue(p: RigParams) -> list[Cause]:
    """Every cause the model can express, with ranges scaled to the rig's parameters."""
    full_opening = p.valve_gain * 10.0
    fields = set(RigParams.model_fields)
    causes = [
        Cause("valve_dynamics", (Param("valve_time_constant", "tau", "s", 0.0, 2e-2, "log1p", 0.0, ref=1e-4, min_positive=_MIN_LAG),),
              "first-order spool lag on both valves", "the spools lag the command"),
        Cause("valve_mismatch", (Param("valve2_gain_ratio", "g2", "-", 0.3, 1.5, "lin", 1.0),),
              "valve 2 opens g2 times valve 1", "valve 2 delivers a different flow than valve 1"),
        Cause("overlap", (Param("spool_overlap", "x_d", "m", 0.0, 0.3 * full_opening, "log1p", 0.0, ref=1e-3 * full_opening),),
              "spool overlap (dead band) on both valves", "the spools have a dead band around centre"),
        Cause("leakage", (Param("leakage_coefficient", "C_ip", "m^3/(s Pa)", 0.0, 1e-10, "log1p", 0.0, ref=1e-13),),
              "cross-piston leakage", "oil leaks across the piston"),
        Cause("friction", (Param("coulomb_friction", "F_c", "N", 0.0, 1000.0, "log1p", 0.0, ref=5.0),),
              "Coulomb friction on the piston", "the piston sees Coulomb friction"),
        Cause("supply_droop", (Param("pump_flow", "Q_p", "m^3/s", 5e-5, 2e-3, "log", math.inf),),
              "finite pump flow into a 0.5 L supply volume", "the pump cannot hold the supply pressure"),
        Cause("junction_loss", (Param("junction_loss", "zeta", "-", 0.0, 5.0, "log1p", 0.0, ref=0.3),),
              "loss on the dynamic head of the tee's main pipe", "the tees lose pressure on the merged flow"),
        Cause("bulk_modulus", (Param("bulk_modulus", "beta_e", "Pa", 1e8, 2e9, "log", p.bulk_modulus),),
              "effective bulk modulus differs from the nominal value", "the oil is softer or stiffer than nominal"),
        Cause("sensor_gain", (Param("sensor_gain", "g_s", "-", 0.5, 2.0, "log", p.sensor_gain),),
              "accelerometer calibration error (pure output scale)", "the accelerometer's calibration is off"),
    ]
    if "valve2_lag" in fields:
        causes.append(Cause("valve2_lag", (Param("valve2_lag", "tau_2", "s", 0.0, 2e-2, "log1p", 0.0, ref=1e-4, min_positive=_MIN_LAG),),
                            "valve 2's spool lags more than valve 1's", "valve 2 responds more slowly than valve 1"))
    if "measurement_delay" in fields:
        causes.append(Cause("measurement_delay", (Param("measurement_delay", "tau_m", "s", 0.0, 5e-3, "log1p", 0.0, ref=1e-5),),
                            "pure delay in the measurement chain (analyser filter group delay, trigger latency)",
                            "the measurement is late against the command (a lag growing linearly with frequency)"))
    if "load_stiffness" in fields and "load_mass" in fields:
        causes.append(Cause("external_load", (Param("load_stiffness", "k_L", "N/m", 0.0, 2e7, "log1p", 0.0, ref=1e4),
                                              Param("load_mass", "m_L", "kg", 0.0, 50.0, "lin", 0.0)),
                            "a specimen on the rod: spring k_L and added mass m_L (F_L of the paper's Eq. 8)",
                            "the rod pushes against a specimen (stiffness and added mass)"))
    if "tank_pressure" in fields:
        causes.append(Cause("tank_pressure", (Param("tank_pressure", "p_T", "Pa", 0.0, 1.5e6, "log1p", 0.0, ref=1e5),),
                            "back-pressure in the return line", "the return line to the tank holds pressure"))
    ps = p.supply_pressure  # a baseline parameter: always a cause
    causes.append(Cause("supply_pressure", (Param("supply_pressure", "p_s", "Pa", 0.7 * ps, 1.3 * ps, "lin", ps),),
                            "the supply pressure differs from the configured value",
                            "the supply pressure is not the configured one"))
    return [_clip_to_valid(c, p) for c in causes]


def cause_names() -> list[str]:
    return [c.name for c in catalogue(RigParams())]
