"""Target amplitudes: the command that reaches a displacement, from the model.

A vibration test is specified as "0.4 mm at 50 Hz", not as a valve command. The
rig's own model gives the first command by inversion at that frequency; a
measured run then corrects it with the model's local slope (the Jacobian
d amplitude / d command), so a second run normally lands.

Everything here is physics of the model (rig/model): the harmonic-1 amplitude of
the displacement as the measurement chain reports it (``simulate_batch``), over
command. The sweep runner only calls ``plan`` and ``correct``.

The envelope: a target is reachable when the model reaches it with at most
100 % command, the piston stays inside the stroke (with a margin for the mean
drift), and the chamber pressures the model needs stay within 0 … p_s (no
cavitation, no pressure above the supply, which no valve can make). The supply
flow it needs is reported beside the pump's capacity when the supply model is
on (a finite ``pump_flow``); with a stiff supply it is reported only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from rig.errors import RigError, SimulationError
from rig.model.params import RigParams
from rig.model.simulate import Mode, run_spec, simulate_batch, simulate_table
from rig.model.table import DEFAULT_PERIODS, command_table

# Commands the inversion samples [%]: dense enough that piecewise-linear
# interpolation of the (smooth, monotone) amplitude curve is within ~0.5 % of it,
# so the first run is normally within the tolerance of a second.
GRID_PCT = (5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0)
MAX_COMMAND_PCT = 100.0
# The piston's excursion may use this share of the half-stroke: the rest is
# margin for the mean position's drift (an asymmetric cylinder creeps) and settling.
STROKE_SHARE = 0.8


class Unreachable(RigError):
    """The rig cannot reach the target: ``limit`` names which limit, ``value`` the need."""

    def __init__(self, message: str, limit: str, needed: float | None = None, available: float | None = None):
        super().__init__(message)
        self.limit = limit
        self.needed = needed
        self.available = available


@dataclass(frozen=True)
class Plan:
    """The model's command for a target and what the model says it needs."""

    frequency_hz: float
    amplitude_mm: float
    mode: str
    command_pct: float
    predicted_mm: float
    slope_mm_per_pct: float  # d amplitude / d command at command_pct (the Jacobian)
    reachable_mm: float  # what 100 % command gives at this frequency
    peak_excursion_mm: float  # max |x| of the model's run (mean drift included)
    chamber_pressure_mpa: tuple[float, float]  # lowest and highest chamber pressure of the run
    peak_flow_l_min: float  # peak cap-side flow A1·|v|

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def amplitude_curve(params: RigParams, frequency_hz: float, mode: Mode | str,
                    commands_pct=GRID_PCT, periods: int = DEFAULT_PERIODS) -> np.ndarray:
    """The model's harmonic-1 amplitude [mm] at each command (NaN where a run failed)."""
    specs = [run_spec(params, frequency_hz, c, Mode(mode), periods) for c in commands_pct]
    out = simulate_batch(specs, raise_errors=False)
    return np.array([np.nan if isinstance(h, SimulationError) else h.amplitude(1) * 1e3 for h in out])


def end_stop_runs(params: RigParams, points, periods: int = DEFAULT_PERIODS) -> list[tuple[float, float, str, str]]:
    """The runs of a command grid that the model says hit the end stop: (frequency, command,
    valves, why) for the largest command at each frequency, single and dual, simulated for
    the whole run (the asymmetric cylinder's mean drifts, so a long run can reach the end cap
    where a short one does not). One parallel batch; an empty list is a grid inside the stroke."""
    worst: dict[float, float] = {}
    for f, c in points:
        worst[f] = max(c, worst.get(f, 0.0))
    runs = [(f, c, m) for f, c in worst.items() for m in (Mode.single, Mode.dual)]
    out = simulate_batch([run_spec(params, f, c, m, periods) for f, c, m in runs], raise_errors=False)
    return [(f, c, m.value, str(r)) for (f, c, m), r in zip(runs, out)
            if isinstance(r, SimulationError) and "end stop" in str(r)]


def full_command_amplitudes(param_sets, frequencies, periods: int = DEFAULT_PERIODS) -> np.ndarray:
    """Harmonic-1 amplitude [mm] at 100 % command, single and dual: array (sets, frequencies, 2),
    NaN where the run fails (an end stop, say). One parallel batch on the local cores."""
    specs = [run_spec(p, f, MAX_COMMAND_PCT, m, periods) for p in param_sets for f in frequencies
             for m in (Mode.single, Mode.dual)]
    out = simulate_batch(specs, raise_errors=False)
    amps = [np.nan if isinstance(h, SimulationError) else h.amplitude(1) * 1e3 for h in out]
    return np.array(amps, dtype=float).reshape(len(param_sets), len(frequencies), 2)


def _invert(commands: np.ndarray, amps: np.ndarray, target_mm: float) -> float:
    """The command whose interpolated amplitude is ``target_mm`` (amps increasing)."""
    c = np.concatenate([[0.0], commands])
    a = np.concatenate([[0.0], amps])
    return float(np.interp(target_mm, a, c))


def _slope(commands: np.ndarray, amps: np.ndarray, command: float) -> float:
    c = np.concatenate([[0.0], commands])
    a = np.concatenate([[0.0], amps])
    i = int(np.clip(np.searchsorted(c, command) - 1, 0, c.size - 2))
    return float((a[i + 1] - a[i]) / (c[i + 1] - c[i]))


def _run_limits(params: RigParams, frequency_hz: float, command_pct: float, mode: Mode,
                periods: int) -> tuple[float, tuple[float, float], float]:
    table = command_table(frequency_hz, command_pct, params.plc_period)
    traj = simulate_table(params, table, mode, periods)
    excursion = float(np.max(np.abs(traj.x))) * 1e3
    lo = float(min(traj.p1.min(), traj.p2.min())) / 1e6
    hi = float(max(traj.p1.max(), traj.p2.max())) / 1e6
    flow = float(np.max(np.abs(traj.v))) * params.cap_area * 6e4
    return excursion, (lo, hi), flow


def plan(params: RigParams, frequency_hz: float, amplitude_mm: float, mode: Mode | str = Mode.dual,
         periods: int = DEFAULT_PERIODS) -> Plan:
    """Invert the model at ``frequency_hz``: the command that gives ``amplitude_mm``.

    Raises ``Unreachable`` naming the limit (command, stroke, chamber pressure,
    supply flow) when the rig cannot reach it, and ``SimulationError`` when the
    model itself cannot run there."""
    mode = Mode(mode)
    if mode is Mode.ideal:
        raise ValueError("a target is reached on the rig: single or dual, not the ideal superposition")
    if not (math.isfinite(amplitude_mm) and amplitude_mm > 0):
        raise ValueError(f"target amplitude {amplitude_mm!r} mm must be a positive number")
    where = f"{amplitude_mm:g} mm at {frequency_hz:g} Hz ({mode.value})"
    half_stroke_mm = params.stroke / 2 * 1e3
    if amplitude_mm > STROKE_SHARE * half_stroke_mm:
        raise Unreachable(f"{where}: the stroke allows ±{STROKE_SHARE * half_stroke_mm:g} mm "
                          f"({STROKE_SHARE:.0%} of ±{half_stroke_mm:g} mm, the rest kept for the mean drift)",
                          "stroke", amplitude_mm, STROKE_SHARE * half_stroke_mm)
    commands = np.array(GRID_PCT)
    amps = amplitude_curve(params, frequency_hz, mode, commands, periods)
    ok = np.isfinite(amps)
    if not ok.all():
        # The runs past the first failure (an end stop, say) are beyond the envelope.
        first_bad = int(np.argmin(ok))
        commands, amps = commands[:first_bad], amps[:first_bad]
    if amps.size == 0:
        raise SimulationError(f"{where}: the model cannot run at {frequency_hz:g} Hz even at {GRID_PCT[0]:g} % command")
    rising = np.flatnonzero(np.diff(amps) <= 0)
    if rising.size:
        # Past its peak more command gives less motion (the supply cannot keep up):
        # only the rising part can be inverted, and its peak is the most the rig reaches.
        peak = int(rising[0]) + 1
        saturated = f"{GRID_PCT[peak - 1]:g} %"
        commands, amps = commands[:peak], amps[:peak]
    else:
        saturated = None
    reachable = float(amps[-1])
    if amplitude_mm > reachable:
        if saturated is not None:
            limit = "supply_flow" if math.isfinite(params.pump_flow) else "saturation"
            raise Unreachable(f"{where}: the model's amplitude stops growing at {saturated} command "
                              f"({reachable:.4g} mm; more command gives less"
                              + (f", the pump's {params.pump_flow * 6e4:.3g} L/min cannot keep up)" if limit == "supply_flow" else ")"),
                              limit, amplitude_mm, reachable)
        if commands[-1] < MAX_COMMAND_PCT:
            raise Unreachable(f"{where}: the model's run at {GRID_PCT[commands.size]:g} % command fails "
                              f"(end stop or divergence); {reachable:.4g} mm at {commands[-1]:g} % is the most it reaches",
                              "stroke", amplitude_mm, reachable)
        raise Unreachable(f"{where}: needs more than 100 % command; the model reaches {reachable:.4g} mm at 100 %",
                          "command", amplitude_mm, reachable)
    command = _invert(commands, amps, amplitude_mm)
    # One refinement at the interpolated command: a secant step on the true curve.
    refined = amplitude_curve(params, frequency_hz, mode, [command], periods)[0]
    slope = _slope(commands, amps, command)
    if math.isfinite(refined) and slope > 0:
        command = float(np.clip(command + (amplitude_mm - refined) / slope, 1e-3, MAX_COMMAND_PCT))
        predicted = amplitude_curve(params, frequency_hz, mode, [command], periods)[0]
    else:
        predicted = refined
    excursion, (p_lo, p_hi), flow = _run_limits(params, frequency_hz, command, mode, periods)
    if excursion > STROKE_SHARE * half_stroke_mm:
        raise Unreachable(f"{where}: the piston would reach {excursion:.3g} mm (mean drift included); "
                          f"the stroke allows ±{STROKE_SHARE * half_stroke_mm:g} mm", "stroke",
                          excursion, STROKE_SHARE * half_stroke_mm)
    ps_mpa = params.supply_pressure / 1e6
    if p_lo <= 0.0:
        raise Unreachable(f"{where}: a chamber would cavitate (lowest chamber pressure {p_lo:.3g} MPa); "
                          "lower the target or raise the supply pressure", "pressure", p_lo, 0.0)
    if p_hi > ps_mpa * 1.001:
        raise Unreachable(f"{where}: a chamber would need {p_hi:.3g} MPa, above the supply's {ps_mpa:g} MPa",
                          "pressure", p_hi, ps_mpa)
    if math.isfinite(params.pump_flow):
        pump = params.pump_flow * 6e4
        if flow > pump:
            raise Unreachable(f"{where}: needs a peak flow of {flow:.3g} L/min, above the pump's {pump:.3g} L/min",
                              "supply_flow", flow, pump)
    return Plan(float(frequency_hz), float(amplitude_mm), mode.value, command, float(predicted),
                slope, reachable, excursion, (p_lo, p_hi), flow)


def local_model(params: RigParams, frequency_hz: float, command_pct: float, mode: Mode | str,
                periods: int = DEFAULT_PERIODS, step_pct: float = 1.0) -> tuple[float, float]:
    """The model's amplitude [mm] at ``command_pct`` and its local slope [mm/%] (a central
    difference of ±``step_pct``, one-sided at the ends of 0…100 %): the Jacobian ``correct`` uses."""
    lo = max(command_pct - step_pct, 1e-3)
    hi = min(command_pct + step_pct, MAX_COMMAND_PCT)
    a, a_lo, a_hi = amplitude_curve(params, frequency_hz, mode, [command_pct, lo, hi], periods)
    if not all(math.isfinite(x) for x in (a, a_lo, a_hi)) or hi <= lo:
        raise SimulationError(f"the model cannot run at {command_pct:.4g} % command, {frequency_hz:g} Hz")
    return float(a), float((a_hi - a_lo) / (hi - lo))


def correct(command_pct: float, measured_mm: float, target_mm: float, slope_mm_per_pct: float,
            predicted_mm: float, previous: tuple[float, float] | None = None) -> float:
    """The next command from a measured run: a Newton step with the model's Jacobian.

    The model's local slope ``slope_mm_per_pct`` is scaled by what the rig gave
    against what the model predicted at this command (``measured_mm`` /
    ``predicted_mm``): an effect the model does not know (a weaker valve, a
    softer oil) scales the plant's slope as it scales its amplitude. From the
    second measured run on (``previous`` = (command, measured) of the run
    before), the secant of the two measured runs is used where it is sound.
    The step is bounded to half…twice the current command, so one bad reading
    cannot throw the valves to full scale."""
    for name, v in (("measured", measured_mm), ("predicted", predicted_mm), ("slope", slope_mm_per_pct)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} {v!r} cannot correct a command (a positive number is needed)")
    plant_slope = slope_mm_per_pct * measured_mm / predicted_mm
    if previous is not None:
        c0, m0 = previous
        if c0 != command_pct and math.isfinite(m0):
            secant = (measured_mm - m0) / (command_pct - c0)
            # only a secant that agrees in sign and within a factor 3 of the model's Jacobian
            if secant > 0 and plant_slope / 3 < secant < plant_slope * 3:
                plant_slope = secant
    nxt = command_pct + (target_mm - measured_mm) / plant_slope
    return float(np.clip(nxt, 0.5 * command_pct, min(2.0 * command_pct, MAX_COMMAND_PCT)))
