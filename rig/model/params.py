"""Model parameters: the spec's table (model.md §1) and the §6 extensions.

Values come from ``config/rig.toml`` (tables ``[model]`` and
``[extensions]``) and are validated here. A bad value raises ``ConfigError``
naming the key, the value and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from dataclasses import dataclass
from typing import Annotated, Any, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from rig.errors import ConfigError, not_text

# The config file of a source checkout. An installed package has none beside
# it; see find_config() for where a config is looked for.
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "rig.toml"
CONFIG_ENV = "RIG_CONFIG"
# A spool lag is 0 (ideal valve) or at least this [s]. Below it no fixed step is
# both fast and accurate (rig.model.numerics), and no real servo valve is that fast.
MIN_SPOOL_LAG = 1e-5
# The tee's margin: eps = (C_d W x_v / A_p)^2 = k_b C^2 at a valve's full opening, the ratio of a
# branch's velocity head rho q^2/(2 A_p^2) to its orifice's own pressure drop q^2/C^2. The closed
# form of spec §3 has g = C^2/(1 - eps): singular at eps = 1, where the orifice's vena contracta
# fills the branch and the branch's conductance sqrt(g) grows without bound. A relative error in
# a valve's C (its C_d, W or x_v) reaches sqrt(g) multiplied by d ln sqrt(g) / d ln C = 1/(1 - eps).
# TEE_EPS_MAX = 0.75 keeps that factor at most 4 (1 - eps >= 1/4, a quarter of the way from the
# singularity) and admits, each alone at the defaults (eps = 0.477), valve 2 up to 15 % stronger
# (0.631), K_v 10 % higher (0.577) and a bore 10 % smaller (0.727). Beyond it a set is refused.
# TEE_EPS_CREDIBLE = 0.25 is where the lossless tee is credible (the factor is 1.33, the branch's
# velocity-of-approach correction 1/sqrt(1 - eps) 15 %); TEE_HEAD_CREDIBLE = 0.5 bounds the main
# pipe's velocity head k_b S^2 as a fraction of p_s - p_j: the merged flow's sensitivity to an
# unmodelled junction loss is d ln S / d zeta = -head/2, so at 0.5 a zeta of 0.4 (a typical
# confluence loss coefficient) would move it by 10 %. Every result carries both (rig.model.tee).
TEE_EPS_MAX = 0.75
TEE_EPS_CREDIBLE = 0.25
TEE_HEAD_CREDIBLE = 0.5


@dataclass(frozen=True)
class Range:
    """The physical range of a parameter, in its SI unit: ``low <= value <= high``, or exactly
    ``off`` (an extension's null value: 0, or inf for a stiff supply) when that lies outside it.

    It is what a real rig of this kind can have, wide enough for every value the diagnosis'
    catalogue searches (rig.diagnose.causes), the studies and the golden defaults use, and narrow
    enough that a value in the wrong unit (6 for 6 MPa, 60 for 60 mm) is refused with the range
    and the unit. One per field, written beside it: ``Annotated[float, Range(...)]``."""

    low: float
    high: float
    unit: str
    off: float | None = None

    def contains(self, value: float) -> bool:
        return (self.off is not None and value == self.off) or (self.low <= value <= self.high)

    def problem(self, name: str, value: float) -> str | None:
        """None when ``value`` is in range, else the sentence that says so (name, unit, range, guess)."""
        if self.contains(value):
            return None
        if not math.isfinite(value) and value != self.off:
            return f"{name} = {value} is not a finite number; {self.unit_phrase(name)}, within {self.span}"
        off = "" if self.off is None else f" (or {_short(self.off)} = off)"
        guess = self.guess(value)
        hint = f"; did you mean {_short(guess)}?" if guess is not None else ""
        return f"{self.unit_phrase(name)}; {_short(value)} is outside {self.span}{off}{hint}"

    def unit_phrase(self, name: str) -> str:
        return f"{name} is a ratio (no unit)" if self.unit == "-" else f"{name} is in {self.unit}"

    @property
    def span(self) -> str:
        return f"{_short(self.low)}–{_short(self.high)}"

    def guess(self, value: float) -> float | None:
        """The value times the unit factor (milli, kilo, mega, bar, centi, ...) that lands in range,
        the one nearest the middle of it (log scale); None if no factor does."""
        if not (math.isfinite(value) and value > 0 and self.low > 0):
            return None
        mid = 0.5 * (math.log10(self.low) + math.log10(self.high))
        found = [value * f for f in _UNIT_FACTORS if self.low <= value * f <= self.high]
        found = [float(f"{v:.12g}") for v in found]
        return min(found, key=lambda v: abs(math.log10(v) - mid)) if found else None


# SI prefixes and the usual non-SI units (bar = 1e5 Pa, cm = 1e-2 m, L = 1e-3 m^3, cm^3, mm^3).
_UNIT_FACTORS = (1e-9, 1e-6, 1e-3, 1e-2, 1e3, 1e5, 1e6, 1e9)


def _short(value: float) -> str:
    """A number as an engineer reads it, never 300 digits: 0.005, 300, 1e5, 6e6, 1e-6, 5.65e-3."""
    if value == 0 or not math.isfinite(value):
        return f"{value:g}"
    # mantissa and exponent from the formatted number itself: dividing by 10**e underflows to 0
    # for a subnormal value (5e-324 gave ZeroDivisionError) and overflows for a huge one
    mantissa, _, exponent = f"{value:.5e}".partition("e")
    e = int(exponent)
    if -3 <= e < 4:
        return f"{value:.6g}"
    return f"{float(mantissa):g}e{e}"


def range_of(name: str) -> Range:
    """The physical range of field ``name`` (KeyError names the field without one)."""
    for m in RigParams.model_fields[name].metadata:
        if isinstance(m, Range):
            return m
    raise KeyError(f"{name} has no physical range; give it one (Annotated[float, Range(...)])")


def range_problem(name: str, value: Any) -> str | None:
    """None when ``value`` of parameter ``name`` (canonical) is a number in its physical range,
    else the sentence that says why not (the name, the unit, the range; never 300 digits)."""
    rng = range_of(name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{name} = {repr(value)[:80]} is not a number"
    try:
        x = float(value)
    except OverflowError:  # a 400-digit integer
        return (f"{name} = an integer of {len(str(abs(int(value))))} digits is not a usable number; "
                f"{rng.unit_phrase(name)}, within {rng.span}")
    return rng.problem(name, x)


def check_range(name: str, value: Any, where: str = "") -> float:
    """``value`` as a float, in the physical range of parameter ``name``; else ConfigError."""
    why = range_problem(name, value)
    if why is not None:
        raise ConfigError(f"{where}: {why}" if where else why)
    return float(value)


class RigParams(BaseModel):
    """All physical parameters of the dual-valve EHES, in SI units; each with its Range."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    # --- baseline (spec §1) -------------------------------------------------
    valve_gain: Annotated[float, Range(1e-6, 1e-3, "m/V")] = Field(1.0e-4, description="K_v, spool opening per volt [m/V]")
    area_gradient: Annotated[float, Range(1e-4, 0.1, "m")] = Field(5.65e-3, description="W [m]")
    discharge_coefficient: Annotated[float, Range(0.1, 1.0, "-")] = Field(0.6, description="C_d [-]")
    supply_pressure: Annotated[float, Range(1e5, 5e7, "Pa")] = Field(6.0e6, description="p_s [Pa]")
    density: Annotated[float, Range(500, 1500, "kg/m^3")] = Field(900.0, description="rho [kg/m^3]")
    piston_diameter: Annotated[float, Range(5e-3, 1.0, "m")] = Field(0.060, description="D [m]")
    rod_diameter: Annotated[float, Range(1e-3, 1.0, "m")] = Field(0.035, description="d [m]")
    stroke: Annotated[float, Range(1e-3, 2.0, "m")] = Field(0.100, description="L_s [m]")
    bulk_modulus: Annotated[float, Range(1e7, 3e9, "Pa")] = Field(7.0e8, description="beta_e [Pa]")
    viscous_damping: Annotated[float, Range(0, 1e6, "N s/m")] = Field(300.0, description="B_p [N s/m]")
    mass: Annotated[float, Range(1e-2, 1e4, "kg")] = Field(10.0, description="m [kg]")
    dead_volume: Annotated[float, Range(1e-8, 1e-2, "m^3")] = Field(5.0e-6, description="V_0 [m^3]")
    tee_bore: Annotated[float, Range(1e-4, 0.1, "m")] = Field(2.5e-3, description="d_p [m]")
    orifice_transition: Annotated[float, Range(1e2, 1e6, "Pa")] = Field(1.0e4, description="p_tr [Pa]")
    plc_period: Annotated[float, Range(1e-4, 1e-2, "s")] = Field(1.0e-3, description="T_s [s]")

    # --- extensions (spec §6); each default is the null value ----------------
    valve_time_constant: Annotated[float, Range(0, 0.05, "s")] = Field(0.0, description="valve_dynamics: tau [s]")
    valve2_gain_ratio: Annotated[float, Range(0.2, 1.5, "-")] = Field(1.0, description="valve_mismatch: g2 [-]")
    spool_overlap: Annotated[float, Range(0, 5e-4, "m")] = Field(0.0, description="overlap: x_d [m]")
    leakage_coefficient: Annotated[float, Range(0, 1e-9, "m^3/(s Pa)")] = Field(0.0, description="leakage: C_ip [m^3/(s Pa)]")
    coulomb_friction: Annotated[float, Range(0, 5e3, "N")] = Field(0.0, description="friction: F_c [N]")
    pump_flow: Annotated[float, Range(1e-6, 1.0, "m^3/s", off=math.inf)] = Field(
        math.inf, description="supply_droop: Q_p [m^3/s]; inf = stiff supply")
    supply_volume: Annotated[float, Range(1e-5, 1.0, "m^3")] = Field(5.0e-4, description="supply_droop: V_s [m^3]")
    junction_loss: Annotated[float, Range(0, 10.0, "-")] = Field(0.0, description="junction_loss: zeta [-]")
    sensor_gain: Annotated[float, Range(0.2, 5.0, "-")] = Field(1.0, description="sensor_gain: g_s [-]")

    # --- the project's wider catalogue (docs/model.md); each default is the null value ---
    measurement_delay: Annotated[float, Range(0, 0.02, "s")] = Field(0.0, description="measurement_delay: tau_m [s]")
    load_stiffness: Annotated[float, Range(0, 1e8, "N/m")] = Field(0.0, description="external_load: k_L [N/m]")
    load_mass: Annotated[float, Range(0, 1e3, "kg")] = Field(0.0, description="external_load: m_L [kg]")
    tank_pressure: Annotated[float, Range(0, 4.0e7, "Pa")] = Field(0.0, description="tank_pressure: p_T [Pa]")
    valve2_lag: Annotated[float, Range(0, 0.05, "s")] = Field(0.0, description="valve2_lag: extra spool lag of valve 2, tau_2 [s]")

    @field_validator("*", mode="before")
    @classmethod
    def _in_range(cls, value: Any, info: ValidationInfo) -> Any:
        """Every field has a physical range (Range); a value outside it is refused with its unit."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value  # pydantic's own "not a number" errors apply
        why = range_problem(str(info.field_name), value)
        if why is not None:
            raise ValueError(why)
        return float(value)

    # --- the tee, the drain, the supply (docs/model.md); each default is the null value
    confluence_coefficient: Annotated[float, Range(0.3, 1.0, "-")] = Field(
        1.0,
        description="paper variant: alpha [-], each feeding valve's conductance where two jets merge "
                    "(a confluence loss of 1/alpha^2 - 1 times the orifice's own pressure drop)")
    drain_junction_loss: Annotated[float, Range(0, 10.0, "-")] = Field(
        0.0,
        description="drain_junction_loss: zeta_d [-], tee loss on the outflow's main-pipe head rho S^2/(2 A_p^2)")
    accumulator_volume: Annotated[float, Range(1e-5, 0.1, "m^3", off=0.0)] = Field(
        0.0, description="supply_droop: gas accumulator volume V_a [m^3] on the supply (0 = none)")
    accumulator_precharge: Annotated[float, Range(1e5, 4.0e7, "Pa", off=0.0)] = Field(
        0.0, description="supply_droop: accumulator gas precharge p_0 [Pa gauge]")
    cavitation_clip: Annotated[bool, Range(0, 1, "-")] = Field(
        False, description="the spec's §4 cavitation clip (forgets the oil that left) instead of the void volume")

    # --- the SM332 output stage (rig/model/output_stage.py, docs/plc-interface.md) --------------
    # 0 is the spec's ideal simultaneous hold at plc_period (the golden numbers); a 12-bit SM332
    # converts its active channels one after another, 0.8 ms each (S7-300 module data manual).
    output_conversion_time: Annotated[float, Range(0, 5e-3, "s")] = Field(
        0.0, description="output stage: SM332 conversion time per channel, t_c [s]; 0 = ideal hold")
    output_channels: Annotated[int, Range(1, 8, "-")] = Field(
        2, description="output stage: active SM332 channels converted in turn (valves on channels 0, 1) [-]")

    @model_validator(mode="after")
    def _physical(self) -> "RigParams":
        for name in ("valve_time_constant", "valve2_lag"):
            tau = getattr(self, name)
            if 0.0 < tau < MIN_SPOOL_LAG:
                raise ValueError(
                    f"{name} = {tau:g} s is below the smallest spool lag the model integrates "
                    f"({MIN_SPOOL_LAG:g} s, far faster than any servo valve); use 0 for an ideal valve"
                )
        if self.output_conversion_time > 0 and self.output_channels * self.output_conversion_time > 10 * self.plc_period:
            raise ValueError(
                f"output stage: {self.output_channels} channels x {self.output_conversion_time:g} s is a module "
                f"cycle of more than 10 PLC periods ({self.plc_period:g} s); no SM332 is that slow"
            )
        if self.tank_pressure >= self.supply_pressure:
            raise ValueError(
                f"tank_pressure = {self.tank_pressure:g} Pa must be below supply_pressure = "
                f"{self.supply_pressure:g} Pa: no flow could leave the supply"
            )
        if self.rod_diameter >= self.piston_diameter:
            raise ValueError(
                f"rod_diameter = {self.rod_diameter:g} m must be smaller than piston_diameter = "
                f"{self.piston_diameter:g} m"
            )
        if self.spool_overlap >= self.valve_gain * 10.0:
            raise ValueError(
                f"spool_overlap = {self.spool_overlap:g} m is not below the full opening "
                f"{self.valve_gain * 10:g} m: the valves would never open"
            )
        # §3: 1 - k_b C_i^2 > 0  <=>  C_d W |x_v,max| < A_p for each valve; and the margin.
        a_p = math.pi * self.tee_bore**2 / 4
        for name, g in (("valve 1", 1.0), ("valve 2", self.valve2_gain_ratio)):
            eff = self.discharge_coefficient * self.area_gradient * self.valve_gain * 10.0 * g
            if eff >= a_p:
                raise ValueError(
                    f"{name} at full opening has effective area C_d*W*x_v = {eff:.4g} m^2, not below the "
                    f"tee bore area A_p = {a_p:.4g} m^2 (tee_bore = {self.tee_bore:g} m); the sink-flow "
                    "closed form (spec §3) requires C_d W |x_v| < A_p"
                )
            eps = (eff / a_p) ** 2
            if eps > TEE_EPS_MAX:
                raise ValueError(
                    f"{name} at full opening has tee ratio eps = (C_d*W*x_v/A_p)^2 = {eps:.3f}, beyond the "
                    f"model's margin {TEE_EPS_MAX:g} (tee_bore = {self.tee_bore:g} m): the sink-flow closed form "
                    f"(spec §3) is singular at eps = 1, and past {TEE_EPS_MAX:g} a 1 % error in the valve's "
                    f"C_d W x_v becomes more than {1 / (1 - TEE_EPS_MAX):g} % in its branch's flow "
                    "(docs/model.md, 'The tee's margin')"
                )
        if self.accumulator_volume > 0 and self.accumulator_precharge >= self.supply_pressure:
            raise ValueError(
                f"accumulator_precharge = {self.accumulator_precharge:g} Pa must be below supply_pressure = "
                f"{self.supply_pressure:g} Pa, or the accumulator holds no oil at the supply pressure"
            )
        return self

    # --- derived ------------------------------------------------------------
    @property
    def cap_area(self) -> float:
        return math.pi * self.piston_diameter**2 / 4

    @property
    def rod_area(self) -> float:
        return math.pi * (self.piston_diameter**2 - self.rod_diameter**2) / 4

    @property
    def tee_area(self) -> float:
        return math.pi * self.tee_bore**2 / 4

    @property
    def tee_epsilon(self) -> float:
        """eps = (C_d W x_v / A_p)^2 of the larger valve at full opening (the tee's margin)."""
        g = max(1.0, self.valve2_gain_ratio)
        return (self.discharge_coefficient * self.area_gradient * self.valve_gain * 10.0 * g / self.tee_area) ** 2

    def with_updates(self, **changes: Any) -> "RigParams":
        return make_params({**self.model_dump(), **changes}, where="parameter update")


# Symbol aliases accepted wherever a parameter is named (CLI --set, diagnosis).
ALIASES = {
    "K_v": "valve_gain",
    "W": "area_gradient",
    "C_d": "discharge_coefficient",
    "p_s": "supply_pressure",
    "rho": "density",
    "D": "piston_diameter",
    "d": "rod_diameter",
    "L_s": "stroke",
    "beta_e": "bulk_modulus",
    "B_p": "viscous_damping",
    "m": "mass",
    "V_0": "dead_volume",
    "d_p": "tee_bore",
    "p_tr": "orifice_transition",
    "T_s": "plc_period",
    "tau": "valve_time_constant",
    "g2": "valve2_gain_ratio",
    "x_d": "spool_overlap",
    "C_ip": "leakage_coefficient",
    "F_c": "coulomb_friction",
    "Q_p": "pump_flow",
    "V_s": "supply_volume",
    "zeta": "junction_loss",
    "g_s": "sensor_gain",
    "tau_m": "measurement_delay",
    "k_L": "load_stiffness",
    "m_L": "load_mass",
    "p_T": "tank_pressure",
    "tau_2": "valve2_lag",
    "alpha": "confluence_coefficient",
    "zeta_d": "drain_junction_loss",
    "V_a": "accumulator_volume",
    "p_0": "accumulator_precharge",
    "t_c": "output_conversion_time",
}


def canonical_name(name: str) -> str:
    name = name.strip()
    if name in RigParams.model_fields:
        return name
    if name in ALIASES:
        return ALIASES[name]
    known = ", ".join(sorted(RigParams.model_fields))
    raise ConfigError(f"unknown model parameter {name!r}; known parameters: {known}")


def _format_validation(err: ValidationError, where: str) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(model)"
        name = str(e["loc"][0]) if e["loc"] else ""
        rng = ""
        if name in RigParams.model_fields:
            r = range_of(name)
            rng = f"; {r.unit_phrase(name)}, within {r.span}"
        value = e.get("input")
        msg = e["msg"].removeprefix("Value error, ")
        if e["loc"] and msg.startswith(name + " "):  # the range check's own sentence names it all
            lines.append(f"{where}: {msg}")
        elif e["loc"]:
            shown = _short(value) if isinstance(value, float) else repr(value)[:80]
            lines.append(f"{where}: {loc} = {shown}: {msg}{rng}")
        else:
            lines.append(f"{where}: {msg}")
    return "\n".join(lines)


def make_params(values: Mapping[str, Any], where: str = "parameters") -> RigParams:
    """Validate a flat mapping of parameter names (or symbols) to values."""
    flat = {canonical_name(k): v for k, v in values.items()}
    try:
        return RigParams(**flat)
    except ValidationError as err:
        raise ConfigError(_format_validation(err, where)) from None


def find_config(path: str | Path | None = None) -> Path | None:
    """The config file to read: ``path``, else $RIG_CONFIG, else ./config/rig.toml, else the
    source checkout's config/rig.toml; None when there is none (the built-in defaults, which
    are the spec's table, then apply). A file that is named but missing is an error."""
    import os

    if path is not None:
        named, how = Path(path), "given"
    elif os.environ.get(CONFIG_ENV):
        named, how = Path(os.environ[CONFIG_ENV]), f"named by ${CONFIG_ENV}"
    else:
        for candidate in (Path.cwd() / "config" / "rig.toml", DEFAULT_CONFIG):
            if candidate.is_file():
                return candidate
        return None
    if not named.is_file():
        raise ConfigError(f"config file {named} ({how}) does not exist")
    return named


def load_config(path: str | Path | None = None) -> dict:
    """Read the TOML config (see find_config); errors name the file and the line."""
    found = find_config(path)
    if found is None:
        return {}
    try:
        with open(found, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {found}: {err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(not_text(f"config file {found}", err, "a TOML config (config/rig.toml)")) from None
    except OSError as err:
        raise ConfigError(f"config file {found}: {err.strerror}") from None


def load_params(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> RigParams:
    """Parameters from the ``[model]`` and ``[extensions]`` tables of a config file."""
    src = find_config(path) or "built-in defaults"
    cfg = load_config(path)
    values: dict[str, Any] = {}
    for table in ("model", "extensions"):
        section = cfg.get(table, {})
        if not isinstance(section, dict):
            raise ConfigError(f"{src}: [{table}] must be a table")
        for key, value in section.items():
            if key not in RigParams.model_fields:
                raise ConfigError(
                    f"{src}: [{table}] {key} is not a model parameter; known: {', '.join(RigParams.model_fields)}"
                )
            values[key] = value
    if overrides:
        values.update({canonical_name(k): v for k, v in overrides.items()})
    return make_params(values, where=str(src))
