"""A sweep request as the API and the dashboard submit it, validated before anything moves.

Numbers are strict: ``true`` is no frequency and ``"20"`` is no command (both used to be
accepted, and ``[true]`` was stored and run as 1 Hz), and NaN and infinities are refused.
(A lone surrogate such as ``"\\ud83d"`` in the label is refused by pydantic itself.)
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator, model_validator

from rig.errors import RigError, TableError
from rig.model.table import FULL_SCALE_COUNTS, SETTLING_PERIODS, command_table

MAX_POINTS = 500
# The model checks a grid before anything moves: the largest command of each frequency, single and
# dual, for the whole run (rig.model.target.end_stop_runs). That costs about 30 simulated seconds a
# CPU second here, and its answer must come within the API's wait for a start; 100 frequencies of
# 200 periods (2,080 simulated seconds) took 109 s and 2.1 GB. A grid whose check would simulate
# more than this is refused at validation.
MAX_CHECK_SIMULATED_S = 2000.0
# The smallest command a point may ask for: the SM332 outputs whole counts, one count being
# 100/27648 = 0.0036 % of 10 V, so 0.01 % is under 3 counts of sine; below one count nothing
# leaves the output at all (5e-324 % passed validation and failed later).
MIN_COMMAND_PCT = 0.01
ONE_COUNT_PCT = 100.0 / FULL_SCALE_COUNTS
# The smallest target amplitude: 1 µm at 5 Hz already needs about 0.013 % of command (under 4
# counts, rig.model.target.plan); a smaller target would ask for a command the output cannot
# resolve.
MIN_AMPLITUDE_MM = 0.001


class SweepRequestError(RigError, ValueError):
    """A sweep request that cannot be run as it stands."""


# JSON numbers only (an integer is a number too), finite; no booleans, no numeric strings.
StrictNumber = Annotated[float, Strict(), Field(allow_inf_nan=False)]
StrictCount = Annotated[int, Strict()]


class SweepRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    frequencies_hz: list[StrictNumber] = Field(..., min_length=1, max_length=100, description="excitation frequencies [Hz]")
    commands_pct: list[StrictNumber] | None = Field(None, min_length=1, max_length=100,
                                                    description="command amplitudes [% of 10 V] (or amplitudes_mm)")
    amplitudes_mm: list[StrictNumber] | None = Field(
        None, min_length=1, max_length=100,
        description="target harmonic-1 displacement amplitudes [mm] (or commands_pct): each point's command is "
                    "found from the active model and corrected from what is measured (docs/service.md)")
    valves: Literal["dual", "single"] = Field("dual", description="with amplitudes_mm: the run whose amplitude is the target")
    target_tolerance_pct: StrictNumber = Field(1.0, ge=0.1, le=20, description="with amplitudes_mm: a point is on target "
                                               "when its measured amplitude is within this [%]")
    target_max_runs: StrictCount = Field(3, ge=1, le=10, description="with amplitudes_mm: measured runs per point at most")
    periods: StrictCount = Field(8, ge=SETTLING_PERIODS + 1, le=200, description="periods per run (4 of them settle)")
    label: str = Field("", max_length=200)
    unattended: Annotated[bool, Strict()] = Field(
        False, description="run without an operator's presence messages (POST /presence on the e-stop listener): "
                           "allowed only where the last commissioning proved the hardwired e-stop chain. An attended "
                           "sweep (the default) e-stops when its operator is not heard for [sweep] presence_timeout_s")

    @field_validator("frequencies_hz")
    @classmethod
    def _frequencies(cls, values: list[float]) -> list[float]:
        for i, f in enumerate(values):
            try:
                command_table(f, 100.0)
            except TableError as err:
                raise ValueError(f"frequencies_hz[{i}]: {err}") from None
        if len(set(values)) != len(values):
            raise ValueError("frequencies_hz holds the same frequency twice")
        return values

    @field_validator("commands_pct")
    @classmethod
    def _commands(cls, values: list[float] | None) -> list[float] | None:
        if values is None:
            return None
        for i, c in enumerate(values):
            if not 0 < c <= 100:
                raise ValueError(f"commands_pct[{i}] = {c:g} % is outside 0–100 % (0 % would measure nothing)")
            if c < MIN_COMMAND_PCT:
                raise ValueError(f"commands_pct[{i}] = {c:g} % is below the smallest command, {MIN_COMMAND_PCT:g} %: "
                                 f"the analog output resolves 1 count = {ONE_COUNT_PCT:.4f} % of 10 V, and a smaller "
                                 "command is a sine of under 3 counts (under 1 count: nothing at all)")
        if len(set(values)) != len(values):
            raise ValueError("commands_pct holds the same command twice")
        return values

    @field_validator("amplitudes_mm")
    @classmethod
    def _amplitudes(cls, values: list[float] | None) -> list[float] | None:
        for i, a in enumerate(values or []):
            if not 0 < a <= 50:
                raise ValueError(f"amplitudes_mm[{i}] = {a:g} mm is outside 0–50 mm (the half-stroke)")
            if a < MIN_AMPLITUDE_MM:
                raise ValueError(f"amplitudes_mm[{i}] = {a:g} mm is below the smallest target, {MIN_AMPLITUDE_MM:g} mm "
                                 f"(1 µm): it would need a command under {MIN_COMMAND_PCT:g} %, which the analog "
                                 "output cannot resolve")
        if values is not None and len(set(values)) != len(values):
            raise ValueError("amplitudes_mm holds the same amplitude twice")
        return values

    @model_validator(mode="after")
    def _one_grid(self) -> "SweepRequest":
        self.check_one_grid()
        return self

    def check_one_grid(self) -> None:
        if (self.commands_pct is None) == (self.amplitudes_mm is None):
            raise ValueError("give either commands_pct (valve commands) or amplitudes_mm (target displacements), "
                             "not both, not neither")
        # compared with the defaults, not with the fields set: the rig process gets the whole dump
        target_only = {k: f.default for k, f in type(self).model_fields.items()
                       if k in ("valves", "target_tolerance_pct", "target_max_runs")}
        if self.commands_pct is not None and any(getattr(self, k) != d for k, d in target_only.items()):
            raise ValueError("valves, target_tolerance_pct and target_max_runs belong to a target sweep (amplitudes_mm); "
                             "a command sweep runs every point single and dual")

    @model_validator(mode="after")
    def _grid_size(self) -> "SweepRequest":
        n = len(self.frequencies_hz) * len(self.levels)
        if n > MAX_POINTS:
            raise ValueError(f"{len(self.frequencies_hz)} frequencies × {len(self.levels)} "
                             f"{'amplitudes' if self.is_target else 'commands'} = {n} points "
                             f"exceed the limit of {MAX_POINTS} per sweep")
        return self

    @model_validator(mode="after")
    def _check_budget(self) -> "SweepRequest":
        cost = self.check_simulated_s()
        if cost > MAX_CHECK_SIMULATED_S:
            raise ValueError(f"the model checks this grid before it runs by simulating {cost:,.0f} s of runs "
                             f"(single and dual, {self.periods} periods at each of {len(self.frequencies_hz)} "
                             f"frequencies); at most {MAX_CHECK_SIMULATED_S:,.0f} s: use fewer periods, fewer "
                             "frequencies or fewer low ones, or split the grid into several sweeps")
        return self

    def check_simulated_s(self) -> float:
        """The simulated seconds of the model's check of this grid: two runs (single, dual) of
        ``periods`` at each frequency."""
        return 2.0 * self.periods * sum(1.0 / f for f in self.frequencies_hz)

    @property
    def is_target(self) -> bool:
        return self.amplitudes_mm is not None

    @property
    def levels(self) -> list[float]:
        """The second axis of the grid: commands [%] or target amplitudes [mm]."""
        return list(self.amplitudes_mm if self.amplitudes_mm is not None else self.commands_pct or [])

    def points(self) -> list[tuple[float, float]]:
        """Sweep order: frequency-major, as the paper's grid is laid out: (frequency, command) or,
        for a target sweep, (frequency, target amplitude in mm)."""
        pts = [(f, c) for f in self.frequencies_hz for c in self.levels]
        if len(pts) > MAX_POINTS:  # only for a request built without validation (model_construct)
            raise SweepRequestError(f"{len(pts)} points exceed the limit of {MAX_POINTS} per sweep")
        return pts
