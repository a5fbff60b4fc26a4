"""Model parameters: the spec's table (model.md §1) and the §6 extensions.

Values come from ``config/rig.toml`` (tables ``[model]`` and
``[extensions]``) and are validated here. A bad value raises ``ConfigError``
naming the key, the value and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rig.errors import ConfigError

# The config file of a source checkout. An installed package has none beside
# it; see find_config() for where a config is looked for.
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "rig.toml"
CONFIG_ENV = "RIG_CONFIG"
# A spool lag is 0 (ideal valve) or at least this [s]. Below it no fixed step is
# both fast and accurate (rig.model.numerics), and no real servo valve is that fast.
MIN_SPOOL_LAG = 1e-5


class RigParams(BaseModel):
    """All physical parameters of the dual-valve EHES, in SI units."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    # --- baseline (spec §1) -------------------------------------------------
    valve_gain: float = Field(1.0e-4, gt=0, le=1e-3, description="K_v, spool opening per volt [m/V]")
    area_gradient: float = Field(5.65e-3, gt=0, le=0.1, description="W [m]")
    discharge_coefficient: float = Field(0.6, gt=0, le=1.0, description="C_d [-]")
    supply_pressure: float = Field(6.0e6, gt=0, le=4.0e7, description="p_s [Pa]")
    density: float = Field(900.0, ge=500, le=1500, description="rho [kg/m^3]")
    piston_diameter: float = Field(0.060, gt=0, le=1.0, description="D [m]")
    rod_diameter: float = Field(0.035, gt=0, le=1.0, description="d [m]")
    stroke: float = Field(0.100, gt=0, le=2.0, description="L_s [m]")
    bulk_modulus: float = Field(7.0e8, ge=1e7, le=3e9, description="beta_e [Pa]")
    viscous_damping: float = Field(300.0, ge=0, le=1e6, description="B_p [N s/m]")
    mass: float = Field(10.0, gt=0, le=1e4, description="m [kg]")
    dead_volume: float = Field(5.0e-6, gt=0, le=1e-2, description="V_0 [m^3]")
    tee_bore: float = Field(2.5e-3, gt=0, le=0.1, description="d_p [m]")
    orifice_transition: float = Field(1.0e4, gt=0, le=1e6, description="p_tr [Pa]")
    plc_period: float = Field(1.0e-3, ge=1e-4, le=1e-2, description="T_s [s]")

    # --- extensions (spec §6); each default is the null value ----------------
    valve_time_constant: float = Field(0.0, ge=0, le=0.05, description="valve_dynamics: tau [s]")
    valve2_gain_ratio: float = Field(1.0, ge=0.2, le=1.5, description="valve_mismatch: g2 [-]")
    spool_overlap: float = Field(0.0, ge=0, le=5e-4, description="overlap: x_d [m]")
    leakage_coefficient: float = Field(0.0, ge=0, le=1e-9, description="leakage: C_ip [m^3/(s Pa)]")
    coulomb_friction: float = Field(0.0, ge=0, le=5e3, description="friction: F_c [N]")
    pump_flow: float = Field(math.inf, gt=0, description="supply_droop: Q_p [m^3/s]; inf = stiff supply")
    supply_volume: float = Field(5.0e-4, gt=0, le=1.0, description="supply_droop: V_s [m^3]")
    junction_loss: float = Field(0.0, ge=0, le=10.0, description="junction_loss: zeta [-]")
    sensor_gain: float = Field(1.0, ge=0.2, le=5.0, description="sensor_gain: g_s [-]")

    # --- the project's wider catalogue (docs/model.md); each default is the null value ---
    measurement_delay: float = Field(0.0, ge=0, le=0.02, description="measurement_delay: tau_m [s]")
    load_stiffness: float = Field(0.0, ge=0, le=1e8, description="external_load: k_L [N/m]")
    load_mass: float = Field(0.0, ge=0, le=1e3, description="external_load: m_L [kg]")
    tank_pressure: float = Field(0.0, ge=0, le=4.0e7, description="tank_pressure: p_T [Pa]")
    valve2_lag: float = Field(0.0, ge=0, le=0.05, description="valve2_lag: extra spool lag of valve 2, tau_2 [s]")

    @model_validator(mode="after")
    def _physical(self) -> "RigParams":
        for name in ("valve_time_constant", "valve2_lag"):
            tau = getattr(self, name)
            if 0.0 < tau < MIN_SPOOL_LAG:
                raise ValueError(
                    f"{name} = {tau:g} s is below the smallest spool lag the model integrates "
                    f"({MIN_SPOOL_LAG:g} s, far faster than any servo valve); use 0 for an ideal valve"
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
        # §3: 1 - k_b C_i^2 > 0  <=>  C_d W |x_v,max| < A_p for each valve.
        a_p = math.pi * self.tee_bore**2 / 4
        for name, g in (("valve 1", 1.0), ("valve 2", self.valve2_gain_ratio)):
            eff = self.discharge_coefficient * self.area_gradient * self.valve_gain * 10.0 * g
            if eff >= a_p:
                raise ValueError(
                    f"{name} at full opening has effective area C_d*W*x_v = {eff:.4g} m^2, not below the "
                    f"tee bore area A_p = {a_p:.4g} m^2 (tee_bore = {self.tee_bore:g} m); the sink-flow "
                    "closed form (spec §3) requires C_d W |x_v| < A_p"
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
        field = RigParams.model_fields.get(str(e["loc"][0])) if e["loc"] else None
        rng = ""
        if field is not None:
            bounds = []
            for m in field.metadata:
                for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
                    v = getattr(m, attr, None)
                    if v is not None:
                        bounds.append(f"{sym} {v:g}")
            if bounds:
                rng = f"; allowed: {' and '.join(bounds)}"
        value = e.get("input")
        msg = e["msg"].removeprefix("Value error, ")
        if e["loc"]:
            lines.append(f"{where}: {loc} = {value!r}: {msg}{rng}")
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
