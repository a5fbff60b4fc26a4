"""The §6 extension catalogue as the diagnosis sees it: one parameter per cause.

Each cause names one ``RigParams`` field, its SI unit, the null value at which
the model is exactly the baseline, and the search range. A parameter whose
plausible values span decades is fitted on a log scale: Q_p, beta_e and g_s on
log10(value); tau, x_d, C_ip and F_c, whose null is 0, on log10(1 + value/ref),
which is linear below ``ref`` and logarithmic above, so the null value is
inside the range. g2 and zeta are fitted on a linear scale. The fit works in
the coordinate ``z``.

The ranges are the physically plausible span of each effect, deliberately
wider than any magnitude used in the tests (docs/diagnosis.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.errors import ConfigError
from rig.model.params import RigParams


@dataclass(frozen=True)
class Cause:
    name: str  # the §6 name, part of the interface
    field: str  # RigParams field
    symbol: str
    unit: str
    low: float  # search range [low, high] in SI units
    high: float
    scale: str  # "lin": z = value; "log": z = log10(value); "log1p": z = log10(1 + value/ref)
    null: float  # value at which the model is the baseline (may be outside the range)
    physics: str
    ref: float = 1.0  # for "log1p": below ref the scale is about linear, above it logarithmic
    min_positive: float = 0.0  # smallest non-null value the fixed-step integrator handles accurately
    # RK4 substeps per PLC sample: screening grid / refinement and validation.
    screen_substeps: int = 10
    fit_substeps: int = 10

    @property
    def log(self) -> bool:
        return self.scale != "lin"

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

    def null_z(self) -> float | None:
        """The null value in the fit coordinate, or None if it lies outside the search range."""
        if not math.isfinite(self.null) or (self.scale == "log" and self.null <= 0):
            return None
        z = self.to_z(self.null)
        lo, hi = self.z_bounds
        return z if lo - 1e-12 <= z <= hi + 1e-12 else None


def catalogue(p: RigParams) -> list[Cause]:
    """The nine causes of model.md §6 with ranges scaled to the rig's parameters."""
    full_opening = p.valve_gain * 10.0  # spool opening at 10 V
    causes = [
        # Fixed-step RK4 on the spool lag diverges for tau < ~2.8 dt and is inaccurate
        # just above; at 20 substeps (dt = 50 us) tau >= 50 us is accurate (docs/diagnosis.md).
        # The screening grid's smallest non-zero tau is ~0.1 ms, where 10 substeps suffice.
        Cause("valve_dynamics", "valve_time_constant", "tau", "s", 0.0, 2e-2, "log1p", 0.0,
              "first-order spool lag on both valves", ref=1e-4, min_positive=5e-5,
              screen_substeps=10, fit_substeps=20),
        Cause("valve_mismatch", "valve2_gain_ratio", "g2", "-", 0.3, 1.5, "lin", 1.0,
              "valve 2 opens g2 times valve 1"),
        Cause("overlap", "spool_overlap", "x_d", "m", 0.0, 0.3 * full_opening, "log1p", 0.0,
              "spool overlap (dead band) on both valves", ref=1e-3 * full_opening),
        Cause("leakage", "leakage_coefficient", "C_ip", "m^3/(s Pa)", 0.0, 1e-10, "log1p", 0.0,
              "cross-piston leakage", ref=1e-13),
        # The friction regularisation tanh(v / 1 mm/s) is stiff: F_c/(m * 1 mm/s) reaches
        # 1e5 1/s at 1 kN, so this cause is fitted with finer RK4 steps (20 substeps keep
        # 600 N within 1e-5 of a 64-substep run; docs/diagnosis.md).
        Cause("friction", "coulomb_friction", "F_c", "N", 0.0, 1000.0, "log1p", 0.0,
              "Coulomb friction on the piston", ref=5.0, fit_substeps=20),
        # Q_p = inf (stiff supply) is not the limit of large Q_p: a pump larger than the
        # demand lifts p_S through the relief law, so the null is outside the range.
        Cause("supply_droop", "pump_flow", "Q_p", "m^3/s", 5e-5, 2e-3, "log", math.inf,
              "finite pump flow into a 0.5 L supply volume"),
        Cause("junction_loss", "junction_loss", "zeta", "-", 0.0, 5.0, "lin", 0.0,
              "loss on the dynamic head of the tee's main pipe"),
        Cause("bulk_modulus", "bulk_modulus", "beta_e", "Pa", 1e8, 2e9, "log", p.bulk_modulus,
              "effective bulk modulus differs from the nominal value"),
        Cause("sensor_gain", "sensor_gain", "g_s", "-", 0.5, 2.0, "log", p.sensor_gain,
              "accelerometer calibration error (pure output scale)"),
    ]
    return [_clip_to_valid(c, p) for c in causes]


def _clip_to_valid(c: Cause, p: RigParams) -> Cause:
    """Shrink the upper bound until the model accepts it (e.g. g2 is limited by C_d W x_v < A_p)."""
    high = c.high
    for _ in range(200):
        try:
            p.with_updates(**{c.field: high})
            break
        except ConfigError:
            high = high * 0.995
    else:  # pragma: no cover - would mean a broken parameter set
        raise ConfigError(f"no valid value of {c.field} in [{c.low:g}, {c.high:g}]")
    if high == c.high:
        return c
    return Cause(**{**c.__dict__, "high": high})


def cause_names() -> list[str]:
    from rig.model.params import RigParams as _P

    return [c.name for c in catalogue(_P())]
