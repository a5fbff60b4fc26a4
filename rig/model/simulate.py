"""Simulation API: runs from INT command tables, batch runs on all cores, the rig stepper.

The input of every run is the INT table itself, as the PLC plays it, so the
live comparison simulates exactly what was sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import Literal, Sequence, overload

import numba
import numpy as np

from rig.errors import SimulationError
from rig.model import kernel as K
from rig.model import output_stage
from rig.model.metrics import Harmonics, PointMetrics, analysis_window, fit_harmonics, fit_harmonics_many, point_metrics
from rig.model.numerics import DEFAULT_SUBSTEPS, substeps_for  # noqa: F401 - DEFAULT_SUBSTEPS re-exported
from rig.model.params import RigParams
from rig.model.table import DEFAULT_PERIODS, PointTable, command_table, expand_table
from rig.model.tee import TeeCredibility, combine, run_credibility

# RK4 substeps per PLC sample: ``substeps=None`` (the default everywhere) takes
# rig.model.numerics.substeps_for(params), which is DEFAULT_SUBSTEPS = 10
# (dt = 0.1 ms, the golden grid to better than 0.01 % in amplitude) for the
# baseline and more where an extension makes the system stiff.


class Mode(str, Enum):
    single = "single"  # valve 1 driven, valve 2 at 0 V
    dual = "dual"  # both driven, sink flow at the tees
    ideal = "ideal"  # both driven, ideal superposition (no sink flow)


def param_vector(p: RigParams) -> np.ndarray:
    v = np.empty(K.N_PARAMS)
    v[K.P_KV] = p.valve_gain
    v[K.P_W] = p.area_gradient
    v[K.P_CD] = p.discharge_coefficient
    v[K.P_PS] = p.supply_pressure
    v[K.P_RHO] = p.density
    v[K.P_A1] = p.cap_area
    v[K.P_A2] = p.rod_area
    v[K.P_LS] = p.stroke
    v[K.P_BETA] = p.bulk_modulus
    v[K.P_BP] = p.viscous_damping
    v[K.P_M] = p.mass
    v[K.P_V0] = p.dead_volume
    v[K.P_AP] = p.tee_area
    v[K.P_PTR] = p.orifice_transition
    v[K.P_TS] = p.plc_period
    v[K.P_TAU] = p.valve_time_constant
    v[K.P_G2] = p.valve2_gain_ratio
    v[K.P_XD] = p.spool_overlap
    v[K.P_CIP] = p.leakage_coefficient
    v[K.P_FC] = p.coulomb_friction
    v[K.P_QP] = p.pump_flow
    v[K.P_VS] = p.supply_volume
    v[K.P_ZETA] = p.junction_loss
    v[K.P_KOR] = p.discharge_coefficient * p.area_gradient * math.sqrt(2.0 / p.density)
    v[K.P_KB] = p.density / (2.0 * p.tee_area * p.tee_area)
    v[K.P_KM] = (1.0 + p.junction_loss) * v[K.P_KB]
    v[K.P_KL] = p.load_stiffness
    v[K.P_MTOT] = p.mass + p.load_mass
    v[K.P_PT] = p.tank_pressure
    v[K.P_TAU2] = p.valve_time_constant + p.valve2_lag
    v[K.P_ALPHA] = p.confluence_coefficient
    v[K.P_ZD] = p.drain_junction_loss
    v[K.P_VA] = p.accumulator_volume
    v[K.P_PA0] = p.accumulator_precharge
    v[K.P_CLIP] = 1.0 if p.cavitation_clip else 0.0
    return v


def initial_state(p: RigParams) -> np.ndarray:
    """x = 0, v = 0, p2 = p_s/2, p1 = p2 A2/A1 (force balance); spools closed; p_S = p_s."""
    s = np.zeros(K.N_STATE)
    s[K.P2] = p.supply_pressure / 2
    s[K.P1] = s[K.P2] * p.rod_area / p.cap_area
    s[K.PSUP] = p.supply_pressure
    return s


@dataclass(frozen=True)
class Trajectory:
    """States of one run at every integrator substep, t = 0 at sample 0 of the table."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    a: np.ndarray
    final_state: np.ndarray
    sensor_gain: float = 1.0
    measurement_delay: float = 0.0
    tee: TeeCredibility = TeeCredibility(0.0, 0.0)  # the tee's credibility in this run (rig.model.tee)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def cavitated_s(self) -> float:
        """Time the run spent with a chamber at 0 Pa (docs/model.md, "Cavitation")."""
        return float(self.final_state[K.CAV_TIME])


def _stage_inputs(p: RigParams, pv: np.ndarray, u1: np.ndarray, u2: np.ndarray, substeps: int, start_sample: int = 0,
                  held: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, tuple[int, int]]:
    """The kernel's inputs through the SM332 output stage (rig.model.output_stage).

    Ideal hold: the counts per PLC sample, ``substeps`` substeps each (the spec's model, unchanged).
    Otherwise: the counts each valve sees per substep, played as samples of one substep of
    T_s / substeps, which is the same time grid and the same recorded rows."""
    if output_stage.is_ideal(p):
        return u1, u2, pv, substeps, held
    f1, f2, after = output_stage.fine_commands(p, u1, u2, substeps, start_sample=start_sample, held=held)
    fine = pv.copy()
    fine[K.P_TS] = p.plc_period / substeps
    return f1, f2, fine, 1, after


def _check_status(status: int, p: RigParams) -> None:
    if status == K.END_STOP:
        raise SimulationError(
            f"end stop reached: the piston travelled beyond ±{p.stroke / 2 * 1e3:g} mm; the run is not a result"
        )
    if status == K.NOT_FINITE:
        raise SimulationError("the simulation diverged (non-finite state); check the parameters")


def _counts_pair(mode: Mode, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = np.ascontiguousarray(counts, dtype=np.int16)
    if mode is Mode.single:
        return c, np.zeros_like(c)
    return c, c


def simulate_counts(
    p: RigParams,
    u1_counts: np.ndarray,
    u2_counts: np.ndarray,
    *,
    ideal: bool = False,
    state0: np.ndarray | None = None,
    substeps: int | None = None,
    t0: float = 0.0,
) -> Trajectory:
    """Simulate the outputs the PLC played, one INT count per valve and PLC sample.

    ``substeps=None`` chooses them for ``p`` (rig.model.numerics.substeps_for)."""
    if substeps is None:
        substeps = substeps_for(p)
    u1 = np.ascontiguousarray(u1_counts, dtype=np.int16)
    u2 = np.ascontiguousarray(u2_counts, dtype=np.int16)
    if u1.shape != u2.shape or u1.ndim != 1:
        raise SimulationError(f"valve command arrays differ in shape: {u1.shape} vs {u2.shape}")
    state = initial_state(p) if state0 is None else np.array(state0, dtype=np.float64)
    tee = run_credibility(p, u1, u2, ideal, (float(state[K.XV1]), float(state[K.XV2])))
    rec = np.empty((u1.size * substeps + 1, 5))
    k1, k2, pv, sub, _ = _stage_inputs(p, param_vector(p), u1, u2, substeps)
    status, rows = K.integrate(state, k1, k2, pv, ideal, sub, rec)
    _check_status(status, p)
    t = t0 + np.arange(rows) * (p.plc_period / substeps)
    return Trajectory(t, rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], rec[:, 4], state, p.sensor_gain,
                      p.measurement_delay, tee)


def simulate_table(
    p: RigParams,
    table: PointTable,
    mode: Mode | str,
    periods: int = DEFAULT_PERIODS,
    substeps: int | None = None,
) -> Trajectory:
    """One run of a point: the table played cyclically for round(N/(f Ts)) samples."""
    mode = Mode(mode)
    counts = expand_table(table.counts, table.run_samples(periods))
    u1, u2 = _counts_pair(mode, counts)
    return simulate_counts(p, u1, u2, ideal=mode is Mode.ideal, substeps=substeps)


def trajectory_harmonics(traj: Trajectory, frequency_hz: float, periods: int = DEFAULT_PERIODS, run_duration_s: float | None = None) -> Harmonics:
    """Periodic displacement of a simulated run as the rig's measurement chain reports it
    (sensor gain and measurement delay applied, see ``as_measured``)."""
    dur = traj.duration if run_duration_s is None else run_duration_s
    h = fit_harmonics(traj.t, traj.x, frequency_hz, analysis_window(frequency_hz, dur, periods))
    h = replace(_with_cavitation(h, traj.final_state), tee_eps=traj.tee.eps, tee_head=traj.tee.head)
    return _measured(h, traj.sensor_gain, traj.measurement_delay)


def _with_cavitation(h: Harmonics, final_state: np.ndarray) -> Harmonics:
    if final_state[K.CAV_TIME] > 0.0:
        return replace(h, cavitated_s=float(final_state[K.CAV_TIME]), max_void_m3=float(final_state[K.VOID_MAX]))
    return h


def _measured(h: Harmonics, gain: float, delay_s: float) -> Harmonics:
    if gain != 1.0:
        h = h.scaled(gain)
    if delay_s != 0.0:
        h = h.delayed(delay_s)
    return h


def as_measured(h: Harmonics, p: RigParams) -> Harmonics:
    """The measurement chain on the model side: what the rig reports of true motion ``h``.

    sensor_gain scales every harmonic; measurement_delay tau_m shifts harmonic k by
    -k w tau_m. That phase shift is exact for the periodic part of the signal; the
    settling transient, which the analysis window skips, is what it leaves out
    (docs/model.md). The physics is never changed by either.
    """
    return _measured(h, p.sensor_gain, p.measurement_delay)


@dataclass(frozen=True)
class RunSpec:
    """One run for the batch API."""

    params: RigParams
    counts: np.ndarray  # INT table (one or more periods), played cyclically
    n_samples: int
    frequency_hz: float
    mode: Mode
    periods: int = DEFAULT_PERIODS


def run_spec(p: RigParams, frequency_hz: float, command_pct: float, mode: Mode | str, periods: int = DEFAULT_PERIODS) -> RunSpec:
    table = command_table(frequency_hz, command_pct, p.plc_period)
    return RunSpec(p, table.counts, table.run_samples(periods), table.frequency_hz, Mode(mode), periods)


@overload
def simulate_batch(specs: Sequence[RunSpec], substeps: int | None = None,
                   raise_errors: Literal[True] = True) -> list[Harmonics]: ...
@overload
def simulate_batch(specs: Sequence[RunSpec], substeps: int | None = None, *,
                   raise_errors: bool) -> list[Harmonics | SimulationError]: ...
@overload
def simulate_batch(specs: Sequence[RunSpec], substeps: int | None,
                   raise_errors: bool) -> list[Harmonics | SimulationError]: ...
def simulate_batch(specs: Sequence[RunSpec], substeps: int | None = None, raise_errors: bool = True) -> list[Harmonics | SimulationError] | list[Harmonics]:
    """Simulate many runs in one call on all cores; return each run's periodic displacement
    as the measurement chain reports it (``as_measured``).

    ``substeps=None`` integrates each run with ``substeps_for`` its parameters (runs
    needing the same number go in one parallel batch); an int forces it for all.
    With ``raise_errors=False`` a failed run (end stop, divergence, parameters too
    stiff) yields its SimulationError in place of the result, so one bad candidate
    does not sink a whole fit.
    """
    if substeps is not None:
        return _batch(list(specs), int(substeps), raise_errors)
    out: list[Harmonics | SimulationError | None] = [None] * len(specs)
    by_n: dict[int, list[int]] = {}
    for i, s in enumerate(specs):
        try:
            by_n.setdefault(substeps_for(s.params), []).append(i)
        except SimulationError as err:
            if raise_errors:
                raise
            out[i] = err
    for n, idx in sorted(by_n.items()):
        for i, h in zip(idx, _batch([specs[i] for i in idx], n, raise_errors)):
            out[i] = h
    return out  # type: ignore[return-value]


def _batch(specs: list[RunSpec], substeps: int, raise_errors: bool) -> list[Harmonics | SimulationError]:
    r = len(specs)
    if r == 0:
        return []
    lmax = max(s.n_samples for s in specs)
    # Runs through a non-ideal SM332 stage go in at one substep per (fine) sample; when any run of
    # the batch does, all do (for the ideal hold that is the same arithmetic: h = T_s / substeps).
    staged = any(not output_stage.is_ideal(s.params) for s in specs)
    per = substeps if staged else 1
    u1 = np.zeros((r, lmax * per), dtype=np.int16)
    u2 = np.zeros((r, lmax * per), dtype=np.int16)
    lengths = np.empty(r, dtype=np.int64)
    pv = np.empty((r, K.N_PARAMS))
    states = np.empty((r, K.N_STATE))
    ideal = np.empty(r, dtype=np.bool_)
    tees = []
    for i, s in enumerate(specs):
        c = expand_table(s.counts, s.n_samples)
        a, b = _counts_pair(s.mode, c)
        tees.append(run_credibility(s.params, a, b, s.mode is Mode.ideal))
        v = param_vector(s.params)
        if staged:
            a, b, v, _, _ = _stage_inputs(s.params, v, a, b, substeps)
            if output_stage.is_ideal(s.params):
                a, b = np.repeat(a, substeps), np.repeat(b, substeps)
                v = v.copy()
                v[K.P_TS] = s.params.plc_period / substeps
        u1[i, : s.n_samples * per] = a
        u2[i, : s.n_samples * per] = b
        lengths[i] = s.n_samples * per
        pv[i] = v
        states[i] = initial_state(s.params)
        ideal[i] = s.mode is Mode.ideal
    rec = np.empty((r, lmax * substeps + 1, 1))  # x only: what the fit needs
    status = np.empty(r, dtype=np.int64)
    rows = np.empty(r, dtype=np.int64)
    K.integrate_batch(states, u1, u2, lengths, pv, ideal, 1 if staged else substeps, rec, status, rows,
                      numba.get_num_threads())
    out: list[Harmonics | SimulationError | None] = [None] * r
    # Runs on the same time grid share one design matrix: fit them in one solve.
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(specs):
        try:
            _check_status(int(status[i]), s.params)
        except SimulationError as err:
            if raise_errors:
                raise
            out[i] = err
            continue
        groups.setdefault((s.frequency_hz, s.n_samples, s.periods, s.params.plc_period), []).append(i)
    for (f, n_samples, periods, ts), idx in groups.items():
        n = n_samples * substeps + 1
        t = np.arange(n) * (ts / substeps)
        window = analysis_window(f, n_samples * ts, periods)
        hs = fit_harmonics_many(t, rec[idx, :n, 0].T, f, window)
        for i, h in zip(idx, hs):
            h = replace(_with_cavitation(h, states[i]), tee_eps=tees[i].eps, tee_head=tees[i].head)
            out[i] = as_measured(h, specs[i].params)
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class PointResult:
    """The three model runs of a point and their metrics."""

    frequency_hz: float
    command_pct: float
    single: Harmonics
    dual: Harmonics
    ideal: Harmonics
    metrics: PointMetrics  # single vs dual
    metrics_ideal: PointMetrics  # single vs dual-ideal

    @property
    def cavitated(self) -> bool:
        """Whether any of the three runs had a chamber at 0 Pa (docs/model.md, "Cavitation")."""
        return self.single.cavitated or self.dual.cavitated or self.ideal.cavitated

    @property
    def tee(self) -> TeeCredibility:
        """The tee's credibility of the point: the worst of its single and dual runs (the ideal
        run has no tee; docs/model.md, "The tee's margin")."""
        return combine([self.single.tee, self.dual.tee])


def simulate_points(
    p: RigParams,
    points: Sequence[tuple[float, float]],
    periods: int = DEFAULT_PERIODS,
    substeps: int | None = None,
) -> list[PointResult]:
    """single, dual and ideal runs of every point, simulated in one parallel batch."""
    specs = [run_spec(p, f, c, m, periods) for f, c in points for m in Mode]
    hs = simulate_batch(specs, substeps)
    out = []
    for i, (f, c) in enumerate(points):
        s, d, ide = hs[3 * i : 3 * i + 3]
        out.append(PointResult(float(f), float(c), s, d, ide, point_metrics(s, d), point_metrics(s, ide)))
    return out


class RigStepper:
    """The model as an emulated rig: advance sample by sample with whatever the PLC outputs.

    ``reset()`` centres the piston (the rig's homing) and restarts the SM332 output stage's time
    origin (t = 0 is sample 0), ``advance()`` plays what OB35 wrote through that stage, and ``acceleration_record()`` resamples what the
    accelerometer saw since the last reset. ``sensor_gain`` and
    ``measurement_delay`` act only on what the accelerometer reports, never the
    physics. ``substeps=None``: 32, or more where ``substeps_for`` asks for more.
    """

    STEPPER_SUBSTEPS = 32

    def __init__(self, params: RigParams, substeps: int | None = None):
        self.params = params
        self.substeps = max(self.STEPPER_SUBSTEPS, substeps_for(params)) if substeps is None else int(substeps)
        self._pv = param_vector(params)
        self.reset()

    def reset(self) -> None:
        self.state = initial_state(self.params)
        self.samples_played = 0
        self._held = (0, 0)  # what the SM332 channels hold (the output stage's state)
        self.sample_end_x = np.zeros(0)
        self._v: list[np.ndarray] = []
        self._x: list[np.ndarray] = []

    @property
    def time(self) -> float:
        return self.samples_played * self.params.plc_period

    def advance(self, u1_counts, u2_counts) -> None:
        u1 = np.atleast_1d(np.asarray(u1_counts, dtype=np.int16))
        u2 = np.atleast_1d(np.asarray(u2_counts, dtype=np.int16))
        if u1.shape != u2.shape:
            raise SimulationError("valve command arrays differ in shape")
        rec = np.empty((u1.size * self.substeps + 1, 5))
        k1, k2, pv, sub, self._held = _stage_inputs(self.params, self._pv, u1, u2, self.substeps,
                                                     self.samples_played, self._held)
        status, rows = K.integrate(self.state, k1, k2, pv, False, sub, rec)
        _check_status(status, self.params)
        # the piston at the end of each sample played (what the transducer reads at the next OB35)
        self.sample_end_x = rec[self.substeps:rows:self.substeps, 0].copy()
        first = 0 if not self._v else 1  # row 0 repeats the previous end
        self._v.append(rec[first:rows, 1].copy())
        self._x.append(rec[first:rows, 0].copy())
        self.samples_played += u1.size

    def acceleration_record(self, sample_rate_hz: float, duration_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t, a) at ``sample_rate_hz`` from t = 0 (the trigger), a in m/s² times the sensor gain.

        The acceleration is the derivative of a cubic spline through the
        integrated velocity. Evaluating the right-hand side at the substeps
        instead (a = f(state)) also samples the sharp pressure transient that
        follows every zero-order-hold step, and its harmonic fit then
        converges only as 1/substeps² (0.05 % low at 32 substeps); the spline
        derivative agrees with the displacement's fit to 3e-5 at 10 or 32.
        """
        from scipy.interpolate import CubicSpline

        if not self._v:
            return np.zeros(0), np.zeros(0)
        v = np.concatenate(self._v)
        t_sim = np.arange(v.size) * (self.params.plc_period / self.substeps)
        end = t_sim[-1] if duration_s is None else min(duration_s, t_sim[-1])
        n = int(math.floor(end * sample_rate_hz + 1e-9)) + 1
        t = np.arange(n) / sample_rate_hz
        # The measurement chain: the analyser sees the motion tau_m late (before the
        # trigger the homed piston is at rest), scaled by the sensor gain.
        delay = self.params.measurement_delay
        if delay == 0.0:
            a = CubicSpline(t_sim, v).derivative()(t)
        else:
            a = np.zeros_like(t)
            seen = t >= delay
            a[seen] = CubicSpline(t_sim, v).derivative()(t[seen] - delay)
        return t, a * self.params.sensor_gain
