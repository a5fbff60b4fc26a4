"""The PLC command table for a sweep point (spec model.md §5).

The table is what the PLC plays: INT counts for an SM332 channel, where
±27648 is ±10 V. It holds the smallest whole number of periods whose length
in PLC samples is an integer, at most ``MAX_TABLE_SAMPLES``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.errors import TableError

FULL_SCALE_COUNTS = 27648
FULL_SCALE_VOLTS = 10.0
MAX_TABLE_SAMPLES = 2000
DEFAULT_PERIODS = 8
SETTLING_PERIODS = 4


def counts_to_volts(counts) -> np.ndarray:
    """SM332 scaling: n counts -> n * 10 V / 27648."""
    return np.asarray(counts, dtype=np.float64) * (FULL_SCALE_VOLTS / FULL_SCALE_COUNTS)


def volts_to_counts(volts) -> np.ndarray:
    """Round volts to INT counts as the spec says, clipped to ±27648.

    Values beyond ±10 V are rejected rather than clipped: such a request is a
    bug upstream, and silently clipping it would change the waveform shape.
    """
    v = np.asarray(volts, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise TableError("command voltage contains NaN or infinity")
    worst = float(np.max(np.abs(v))) if v.size else 0.0
    if worst > FULL_SCALE_VOLTS * (1 + 1e-12):
        raise TableError(f"command voltage {worst:.6g} V is beyond the SM332 range of ±10 V")
    n = np.round(v * (FULL_SCALE_COUNTS / FULL_SCALE_VOLTS))
    return np.clip(n, -FULL_SCALE_COUNTS, FULL_SCALE_COUNTS).astype(np.int16)


def _samples_per_period(frequency_hz: float, plc_period: float) -> Fraction:
    # Work in exact rationals so 1/(f*Ts) = 33.333.. is recognised as 100/3.
    return 1 / (Fraction(str(frequency_hz)) * Fraction(str(plc_period)))


def periods_in_table(frequency_hz: float, plc_period: float = 1e-3) -> int | None:
    """Smallest k with k/(f Ts) an integer <= MAX_TABLE_SAMPLES, or None."""
    if frequency_hz <= 0:
        return None
    spp = _samples_per_period(frequency_hz, plc_period)
    k = spp.denominator  # k * p/q is an integer iff q divides k
    if k * spp > MAX_TABLE_SAMPLES:
        return None
    return int(k)


def nearest_workable_frequencies(frequency_hz: float, plc_period: float = 1e-3, count: int = 2) -> list[float]:
    """Workable frequencies closest to ``frequency_hz`` (on a 0.001 Hz grid), below and above."""
    below = above = None
    step = Fraction(1, 1000)
    f = Fraction(str(frequency_hz)).limit_denominator(1000)
    lo, hi = f, f
    for _ in range(200000):
        lo -= step
        hi += step
        if below is None and lo > 0 and periods_in_table(float(lo), plc_period) is not None:
            below = float(lo)
        if above is None and periods_in_table(float(hi), plc_period) is not None:
            above = float(hi)
        if below is not None and above is not None:
            break
    out = [x for x in (below, above) if x is not None]
    return out[:count]


@dataclass(frozen=True)
class PointTable:
    """The command table of one sweep point, and how long a run plays it."""

    frequency_hz: float
    command_pct: float
    plc_period: float
    periods_in_table: int
    counts: np.ndarray  # int16, one or more whole periods

    def run_samples(self, periods: int = DEFAULT_PERIODS) -> int:
        """round(N / (f Ts)) samples: the run length for N periods."""
        return int(round(periods / (self.frequency_hz * self.plc_period)))


# The rig's frequency range, one for the API, the CLI and the model: at the top a period must
# hold MIN_SAMPLES_PER_PERIOD PLC cycles (200 Hz at 1 ms: a sine of 5 steps, its harmonic 1 still
# 0.94 of the command; fewer steps are a staircase, not an excitation); at the bottom the table
# of whole periods stays within MAX_TABLE_SAMPLES (one period of 2,000 cycles: 0.5 Hz at 1 ms).
MIN_SAMPLES_PER_PERIOD = 5


def min_frequency_hz(plc_period: float = 1e-3) -> float:
    return 1.0 / (MAX_TABLE_SAMPLES * plc_period)


def max_frequency_hz(plc_period: float = 1e-3) -> float:
    return 1.0 / (MIN_SAMPLES_PER_PERIOD * plc_period)


def frequency_range_text(plc_period: float = 1e-3) -> str:
    return (f"{min_frequency_hz(plc_period):g}–{max_frequency_hz(plc_period):g} Hz (a period of at most "
            f"{MAX_TABLE_SAMPLES} and at least {MIN_SAMPLES_PER_PERIOD} PLC cycles of {plc_period * 1e3:g} ms)")


def command_table(frequency_hz: float, command_pct: float, plc_period: float = 1e-3) -> PointTable:
    """Build the INT table U sin(2π f n Ts), U = c/100 * 10 V, for one point."""
    if not np.isfinite(frequency_hz) or frequency_hz <= 0:
        raise TableError(f"frequency {frequency_hz!r} Hz must be a positive number")
    if not min_frequency_hz(plc_period) * (1 - 1e-12) <= frequency_hz <= max_frequency_hz(plc_period) * (1 + 1e-12):
        raise TableError(f"frequency {frequency_hz:g} Hz is outside the rig's {frequency_range_text(plc_period)}")
    if not np.isfinite(command_pct) or not 0 <= command_pct <= 100:
        raise TableError(f"command {command_pct!r} % is outside 0–100 %")
    k = periods_in_table(frequency_hz, plc_period)
    if k is None:
        near = nearest_workable_frequencies(frequency_hz, plc_period)
        near_s = " or ".join(f"{x:g} Hz" for x in near)
        raise TableError(
            f"frequency {frequency_hz:g} Hz has no whole-period table of at most "
            f"{MAX_TABLE_SAMPLES} samples at a PLC period of {plc_period * 1e3:g} ms; "
            f"nearest that work: {near_s}"
        )
    length = int(k * _samples_per_period(frequency_hz, plc_period))
    n = np.arange(length)
    amplitude = command_pct / 100.0 * FULL_SCALE_VOLTS
    volts = amplitude * np.sin(2 * np.pi * frequency_hz * n * plc_period)
    return PointTable(float(frequency_hz), float(command_pct), float(plc_period), k, volts_to_counts(volts))


def expand_table(counts: np.ndarray, n_samples: int) -> np.ndarray:
    """Play ``counts`` cyclically for ``n_samples`` samples (what the PLC outputs)."""
    counts = np.asarray(counts)
    if counts.size == 0:
        raise TableError("command table is empty")
    return np.resize(counts, n_samples)
