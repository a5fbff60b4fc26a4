"""A sweep request as the API and the dashboard submit it, validated before anything moves."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

from rig.errors import TableError
from rig.model.table import SETTLING_PERIODS, command_table

MAX_POINTS = 500


class SweepRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    frequencies_hz: list[float] = Field(..., min_length=1, max_length=100, description="excitation frequencies [Hz]")
    commands_pct: list[float] = Field(..., min_length=1, max_length=100, description="command amplitudes [% of 10 V]")
    periods: int = Field(8, ge=SETTLING_PERIODS + 1, le=200, description="periods per run (4 of them settle)")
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

    def points(self) -> list[tuple[float, float]]:
        """Sweep order: frequency-major, as the paper's grid is laid out."""
        pts = [(f, c) for f in self.frequencies_hz for c in self.commands_pct]
        if len(pts) > MAX_POINTS:
            raise ValueError(f"{len(pts)} points exceed the limit of {MAX_POINTS} per sweep")
        return pts
