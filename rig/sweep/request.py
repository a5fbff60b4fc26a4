"""A sweep request as the API and the dashboard submit it, validated before anything moves.

Numbers are strict: ``true`` is no frequency and ``"20"`` is no command (both used to be
accepted, and ``[true]`` was stored and run as 1 Hz), and NaN and infinities are refused.
(A lone surrogate such as ``"\\ud83d"`` in the label is refused by pydantic itself.)
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator, model_validator

from rig.errors import RigError, TableError
from rig.model.table import SETTLING_PERIODS, command_table

MAX_POINTS = 500


class SweepRequestError(RigError, ValueError):
    """A sweep request that cannot be run as it stands."""


# JSON numbers only (an integer is a number too), finite; no booleans, no numeric strings.
StrictNumber = Annotated[float, Strict(), Field(allow_inf_nan=False)]
StrictCount = Annotated[int, Strict()]


class SweepRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    frequencies_hz: list[StrictNumber] = Field(..., min_length=1, max_length=100, description="excitation frequencies [Hz]")
    commands_pct: list[StrictNumber] = Field(..., min_length=1, max_length=100, description="command amplitudes [% of 10 V]")
    periods: StrictCount = Field(8, ge=SETTLING_PERIODS + 1, le=200, description="periods per run (4 of them settle)")
    label: str = Field("", max_length=200)

    @field_validator("frequencies_hz")
    @classmethod
    def _frequencies(cls, values: list[float]) -> list[float]:
        for i, f in enumerate(values):
            if not 0.1 <= f <= 200:
                raise ValueError(f"frequencies_hz[{i}] = {f:g} Hz is outside 0.1–200 Hz")
            try:
                command_table(f, 100.0)
            except TableError as err:
                raise ValueError(f"frequencies_hz[{i}]: {err}") from None
        if len(set(values)) != len(values):
            raise ValueError("frequencies_hz holds the same frequency twice")
        return values

    @field_validator("commands_pct")
    @classmethod
    def _commands(cls, values: list[float]) -> list[float]:
        for i, c in enumerate(values):
            if not 0 < c <= 100:
                raise ValueError(f"commands_pct[{i}] = {c:g} % is outside 0–100 % (0 % would measure nothing)")
        if len(set(values)) != len(values):
            raise ValueError("commands_pct holds the same command twice")
        return values

    @model_validator(mode="after")
    def _grid_size(self) -> "SweepRequest":
        n = len(self.frequencies_hz) * len(self.commands_pct)
        if n > MAX_POINTS:
            raise ValueError(f"{len(self.frequencies_hz)} frequencies × {len(self.commands_pct)} commands = {n} points "
                             f"exceed the limit of {MAX_POINTS} per sweep")
        return self

    def points(self) -> list[tuple[float, float]]:
        """Sweep order: frequency-major, as the paper's grid is laid out."""
        pts = [(f, c) for f in self.frequencies_hz for c in self.commands_pct]
        if len(pts) > MAX_POINTS:  # only for a request built without validation (model_construct)
            raise SweepRequestError(f"{len(pts)} points exceed the limit of {MAX_POINTS} per sweep")
        return pts
