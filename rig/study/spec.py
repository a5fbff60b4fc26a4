"""What a study varies, parsed from the command line and checked before a single run.

Every error is a one-line ``ConfigError`` naming the option, the text and what is wrong:
an unknown field, an empty or reversed range, a value ``RigParams`` rejects, a frequency the
PLC table cannot play.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from rig.errors import ConfigError, RigError
from rig.model.params import RigParams, canonical_name, check_range
from rig.model.simulate import Mode, RunSpec, run_spec


@dataclass(frozen=True)
class Axis:
    """One varied RigParams field: its grid values (envelope) or its range (sensitivity)."""

    name: str
    low: float
    high: float
    values: tuple[float, ...]


def _number(text: str, option: str, item: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{option} {item!r}: {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{option} {item!r}: {text.strip()!r} is not a finite number")
    return v


def _field(name: str, option: str, item: str) -> str:
    if not name.strip():
        raise ConfigError(f"{option} {item!r}: expected NAME=LO:HI")
    try:
        return canonical_name(name)
    except ConfigError as err:
        raise ConfigError(f"{option} {item!r}: {err}") from None


def parse_grid_axis(item: str, option: str = "--vary") -> Axis:
    """``NAME=LO:HI:N`` (N values from LO to HI inclusive) or ``NAME=V1,V2,...``."""
    name, sep, rest = item.partition("=")
    if not sep:
        raise ConfigError(f"{option} {item!r}: expected NAME=LO:HI:N or NAME=V1,V2,...")
    field = _field(name, option, item)
    if ":" in rest:
        parts = rest.split(":")
        if len(parts) != 3:
            raise ConfigError(f"{option} {item!r}: expected NAME=LO:HI:N (N values from LO to HI)")
        lo, hi = _number(parts[0], option, item), _number(parts[1], option, item)
        try:
            n = int(parts[2])
        except ValueError:
            raise ConfigError(f"{option} {item!r}: the count {parts[2]!r} is not a whole number") from None
        if n < 1:
            raise ConfigError(f"{option} {item!r}: the range is empty (N = {n})")
        if hi < lo:
            raise ConfigError(f"{option} {item!r}: HI {hi:g} is below LO {lo:g}")
        if n == 1 and hi != lo:
            raise ConfigError(f"{option} {item!r}: one value cannot span {lo:g} to {hi:g}; give N >= 2")
        if n > 1 and hi == lo:
            raise ConfigError(f"{option} {item!r}: the range {lo:g}:{hi:g} is empty")
        values = tuple(float(v) for v in np.linspace(lo, hi, n))
    else:
        values = tuple(_number(v, option, item) for v in rest.split(",") if v.strip())
        if not values:
            raise ConfigError(f"{option} {item!r}: no values")
        if len(set(values)) != len(values):
            raise ConfigError(f"{option} {item!r}: a value is repeated")
    _in_range(field, values, option, item)
    return Axis(field, min(values), max(values), values)


def _in_range(field: str, values: Sequence[float], option: str, item: str) -> None:
    """Every value of an axis within the parameter's physical range (a wrong unit is refused)."""
    for v in values:
        check_range(field, v, f"{option} {item!r}")


def parse_range(item: str, option: str = "--vary") -> Axis:
    """``NAME=LO:HI`` with LO < HI, for sampling."""
    name, sep, rest = item.partition("=")
    parts = rest.split(":")
    if not sep or len(parts) != 2:
        raise ConfigError(f"{option} {item!r}: expected NAME=LO:HI")
    field = _field(name, option, item)
    lo, hi = _number(parts[0], option, item), _number(parts[1], option, item)
    if not hi > lo:
        raise ConfigError(f"{option} {item!r}: the range {lo:g}:{hi:g} is empty (HI must exceed LO)")
    _in_range(field, (lo, hi), option, item)
    return Axis(field, lo, hi, (lo, hi))


def check_axes(axes: Sequence[Axis], option: str = "--vary") -> None:
    if not axes:
        raise ConfigError(f"give at least one {option} NAME=...")
    seen: set[str] = set()
    for a in axes:
        if a.name in seen:
            raise ConfigError(f"{option}: {a.name} is varied twice")
        seen.add(a.name)


def parse_numbers(text: str, option: str, low: float, high: float, unit: str) -> list[float]:
    """A comma-separated list of numbers within (low, high]."""
    vals = [_number(v, option, text) for v in text.split(",") if v.strip()]
    if not vals:
        raise ConfigError(f"{option} {text!r}: no values")
    for v in vals:
        if not (low < v <= high):
            raise ConfigError(f"{option} {text!r}: {v:g} {unit} is outside ({low:g}, {high:g}]")
    if len(set(vals)) != len(vals):
        raise ConfigError(f"{option} {text!r}: a value is repeated")
    return vals


def parse_points(items: Iterable[str], option: str = "--at") -> list[tuple[float, float]]:
    """``F:C`` items (frequency in Hz, command in %), each possibly comma-separated."""
    out: list[tuple[float, float]] = []
    for item in items:
        for part in item.split(","):
            f, sep, c = part.partition(":")
            if not sep:
                raise ConfigError(f"{option} {part!r}: expected FREQUENCY_HZ:COMMAND_PCT, e.g. 20:100")
            fv, cv = _number(f, option, part), _number(c, option, part)
            if not fv > 0:
                raise ConfigError(f"{option} {part!r}: the frequency must be positive")
            if not (0 < cv <= 100):
                raise ConfigError(f"{option} {part!r}: the command {cv:g} % is outside (0, 100]")
            out.append((fv, cv))
    if not out:
        raise ConfigError(f"give at least one {option} FREQUENCY_HZ:COMMAND_PCT")
    if len(set(out)) != len(out):
        raise ConfigError(f"{option}: a point is repeated")
    return out


def params_at(base: RigParams, values: Mapping[str, float]) -> RigParams:
    """``base`` with ``values`` set; a value RigParams rejects is a one-line error naming it."""
    try:
        return base.with_updates(**values)
    except RigError as err:
        where = ", ".join(f"{k}={v:g}" for k, v in values.items())
        detail = "; ".join(line.removeprefix("parameter update: ") for line in str(err).splitlines())
        raise ConfigError(f"the model rejects {where}: {detail}") from None


class PointSpecs:
    """The single and dual runs of every (f, c) for any parameter set, in that order.

    The PLC command table depends only on (f, c, T_s), so it is built once per T_s and reused;
    a point the table cannot play is a one-line error.
    """

    def __init__(self, points: Sequence[tuple[float, float]], periods: int):
        self.points = list(points)
        self.periods = periods
        self._templates: dict[float, list[RunSpec]] = {}

    def __call__(self, params: RigParams) -> list[RunSpec]:
        tpl = self._templates.get(params.plc_period)
        if tpl is None:
            tpl = []
            for f, c in self.points:
                try:
                    tpl.append(run_spec(params, f, c, Mode.single, self.periods))
                    tpl.append(run_spec(params, f, c, Mode.dual, self.periods))
                except RigError as err:
                    raise ConfigError(f"point {f:g} Hz / {c:g} % at plc_period {params.plc_period:g} s: {err}") from None
            self._templates[params.plc_period] = tpl
        return [dataclasses.replace(t, params=params) for t in tpl]
