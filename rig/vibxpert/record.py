"""The typed record of one VIBXPERT II time-waveform export (spec measurements.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.model.metrics import Harmonics, analysis_window, fit_harmonics
from rig.model.table import DEFAULT_PERIODS

STANDARD_GRAVITY = 9.80665


@dataclass(frozen=True)
class ExportRecord:
    """One export: samples in SI units and the time axis relative to the PLC trigger."""

    quantity: str  # "acceleration", "velocity" or "displacement"
    unit: str  # the unit as written in the file, e.g. "g" or "m/s²"
    sample_rate_hz: float
    values: np.ndarray  # SI: m/s², m/s or m
    trigger_delay_s: float = 0.0
    metadata: dict[str, str] = field(default_factory=dict)  # every header line, key as written
    source: str = "<memory>"  # file path or "<serial PORT>"

    @property
    def t(self) -> np.ndarray:
        """Seconds since the PLC trigger (sample 0 of the command table)."""
        return self.trigger_delay_s + np.arange(self.values.size) / self.sample_rate_hz

    def harmonics(self, frequency_hz: float, run_duration_s: float, periods: int = DEFAULT_PERIODS) -> Harmonics:
        """Periodic displacement of this record through the model package's metrics."""
        return fit_harmonics(
            self.t,
            self.values,
            frequency_hz,
            analysis_window(frequency_hz, run_duration_s, periods),
            quantity=self.quantity,
            sample_rate_hz=self.sample_rate_hz,
        )
