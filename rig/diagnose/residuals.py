"""Measured runs and the residual of a run against a model run.

The residual of run i is a vector of six numbers on one scale, each divided by
the tolerance the issue states for the measurement chain (0.5 % amplitude,
0.5 degrees phase; distortion on the amplitude's scale):

    [ ln(|H1m| / |H1s|) / 0.005,
      wrap(arg H1m - arg H1s) / 0.5 deg,
      Re, Im of (D2m - D2s) / 0.005,
      Re, Im of (D3m - D3s) / 0.005 ]

H1 is harmonic 1 of the periodic displacement (model.md §5) and
D_k = H_k |H1|^(k-1) / H1^k the shape of harmonic k relative to the
fundamental (independent of a time shift), so D2 and D3 carry the change in
harmonic distortion. One unit of residual is one tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from rig.errors import RigError
from rig.model.metrics import Harmonics
from rig.model.params import RigParams
from rig.model.table import DEFAULT_PERIODS, command_table
from rig.protocol.errors import DiagnosisInputError

# Tolerances of one residual unit (the "accuracy of the measurement chain").
TOL_AMPLITUDE = 0.005  # 0.5 % amplitude
TOL_PHASE_DEG = 0.5  # 0.5 degrees
TOL_DISTORTION = 0.005  # 0.5 % of the fundamental
# What practice_none shows the chain achieves against the spec (data/README.md),
# in the same units: 0.15 % amplitude, 0.05 deg phase; distortion assumed like amplitude.
CHAIN_AMPLITUDE = 0.0015
CHAIN_PHASE_DEG = 0.05
CHAIN_DISTORTION = 0.0015

COMPONENTS = ("amplitude", "phase", "h2_re", "h2_im", "h3_re", "h3_im")
N_COMPONENTS = len(COMPONENTS)
TOLERANCE = np.array([TOL_AMPLITUDE, math.radians(TOL_PHASE_DEG)] + [TOL_DISTORTION] * 4)
CHAIN = np.array([CHAIN_AMPLITUDE / TOL_AMPLITUDE, CHAIN_PHASE_DEG / TOL_PHASE_DEG] + [CHAIN_DISTORTION / TOL_DISTORTION] * 4)
# A model run that fails (end stop) or barely moves gets this residual on every
# component: far worse than any real fit, but finite so the fit stays defined.
PENALTY = 1.0e3


@dataclass(frozen=True)
class MeasuredRun:
    """One measured run reduced to its periodic displacement."""

    frequency_hz: float
    command_pct: float
    mode: str  # "single" or "dual"
    periods: int
    harmonics: Harmonics
    source: str = "<memory>"
    noise: np.ndarray | None = None  # standard errors of the 6 components (noise.py), natural units
    hum: dict | None = field(default=None, compare=False, repr=False)  # mains lines fitted in the record (noise.py)
    notes: tuple[str, ...] = ()  # why this run's measurement is less sure than the others (noise.with_hum)

    @property
    def key(self) -> tuple[float, float, str]:
        return (self.frequency_hz, self.command_pct, self.mode)

    @property
    def point(self) -> tuple[float, float]:
        return (self.frequency_hz, self.command_pct)


def _get(obj: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return default


def run_duration_s(p: RigParams, frequency_hz: float, command_pct: float, periods: int) -> float:
    """How long the PLC plays a run: round(N/(f Ts)) samples (model.md §5)."""
    return command_table(frequency_hz, command_pct, p.plc_period).run_samples(periods) * p.plc_period


def measured_runs(runs: Iterable[Any], p: RigParams) -> list[MeasuredRun]:
    """Reduce the runs of a sweep to MeasuredRun.

    Each run is an object or dict with ``frequency_hz``, ``command_pct``,
    ``valves`` (or ``mode``) and either ``record`` (an ExportRecord) or
    ``harmonics``; ``periods`` defaults to 8.
    """
    out: list[MeasuredRun] = []
    for i, r in enumerate(runs):
        if isinstance(r, MeasuredRun):
            out.append(r)
            continue
        f = _get(r, "frequency_hz")
        c = _get(r, "command_pct")
        mode = _get(r, "valves", "mode")
        mode = getattr(mode, "value", mode)
        periods = int(_get(r, "periods", default=None) or DEFAULT_PERIODS)
        if f is None or c is None or mode is None:
            raise DiagnosisInputError(f"run {i + 1} lacks frequency_hz, command_pct or valves")
        mode = str(mode).strip().lower()
        if mode not in ("single", "dual"):
            raise DiagnosisInputError(f"run {i + 1}: valves {mode!r} is neither 'single' nor 'dual'")
        rec = _get(r, "record")
        h = _get(r, "harmonics")
        source = str(_get(r, "source", "file", default=None) or getattr(rec, "source", "<memory>"))
        noise = None
        hum = None
        if h is None:
            if rec is None:
                raise DiagnosisInputError(f"run {i + 1} ({source}) has neither a record nor harmonics")
            try:
                dur = run_duration_s(p, float(f), float(c), periods)
                h = rec.harmonics(float(f), dur, periods)
            except RigError as err:
                raise DiagnosisInputError(f"{source}: {err}") from None
            if np.all(np.isfinite(h.coeffs[:3])) and abs(h.coeffs[0]) > 0:
                from rig.diagnose.noise import record_noise_and_hum

                got = record_noise_and_hum(rec, h, float(f), dur, periods)
                if got is not None:
                    noise, hum = got
        if not np.all(np.isfinite(h.coeffs[:3])) or abs(h.coeffs[0]) == 0:
            raise DiagnosisInputError(f"{source}: the record has no periodic motion at {f:g} Hz")
        out.append(MeasuredRun(float(f), float(c), mode, periods, h, source, noise, hum))
    from rig.diagnose.noise import with_hum

    return with_hum(out)


def check_runs(runs: Sequence[MeasuredRun]) -> None:
    """The issue's 'unusable data': too few runs, duplicates, points without both modes."""
    if not runs:
        raise DiagnosisInputError("the sweep holds no runs")
    seen: dict[tuple, MeasuredRun] = {}
    for r in runs:
        key = (r.frequency_hz, r.command_pct, r.mode)
        if key in seen:
            raise DiagnosisInputError(
                f"two {r.mode} runs at f = {r.frequency_hz:g} Hz, c = {r.command_pct:g} %: "
                f"{seen[key].source} and {r.source}"
            )
        seen[key] = r
    incomplete = sorted(
        {(f, c) for (f, c, _m) in seen if not ((f, c, "single") in seen and (f, c, "dual") in seen)}
    )
    if incomplete:
        pts = ", ".join(f"{f:g} Hz/{c:g} %" for f, c in incomplete)
        raise DiagnosisInputError(f"incomplete points (a single and a dual run are both needed): {pts}")
    freqs = {r.frequency_hz for r in runs}
    if len(freqs) < 3:
        raise DiagnosisInputError(
            f"the sweep has {len(freqs)} frequencies; the diagnosis validates by leaving one frequency "
            "out and needs at least 3"
        )


def shape(h: Harmonics, k: int) -> complex:
    """D_k = H_k |H1|^(k-1) / H1^k (0 if harmonic k is not resolved)."""
    if k > len(h.coeffs):
        return 0.0j
    h1 = h.coeffs[0]
    a1 = abs(h1)
    if a1 == 0:
        return 0.0j
    return complex(h.coeffs[k - 1] * a1 ** (k - 1) / h1**k)


def residual(measured: Harmonics, simulated: Harmonics | Exception | None) -> np.ndarray:
    """The six-component residual of one run (see module docstring), in tolerance units."""
    if simulated is None or isinstance(simulated, Exception):
        return np.full(N_COMPONENTS, PENALTY)
    hm, hs = measured.coeffs[0], simulated.coeffs[0]
    if not (abs(hs) > 1e-6 * abs(hm)) or not np.all(np.isfinite(simulated.coeffs[:3])):
        return np.full(N_COMPONENTS, PENALTY)
    ratio = hm / hs
    d2 = shape(measured, 2) - shape(simulated, 2)
    d3 = shape(measured, 3) - shape(simulated, 3)
    raw = np.array([math.log(abs(ratio)), math.atan2(ratio.imag, ratio.real), d2.real, d2.imag, d3.real, d3.imag])
    return np.clip(raw / TOLERANCE, -PENALTY, PENALTY)


def thd(h: Harmonics) -> float:
    """Total harmonic distortion of the periodic displacement: |H2..Hk| / |H1|."""
    a1 = abs(h.coeffs[0])
    return float(np.sqrt(np.sum(np.abs(h.coeffs[1:]) ** 2)) / a1) if a1 > 0 else float("nan")
