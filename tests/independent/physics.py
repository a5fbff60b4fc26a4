"""The rig's physics, written again from /work/shared/spec/model.md (§1-§4, §6) and docs/model.md.

Nothing here is imported from rig/: parameters, the command table, the valves, the tees, the
cylinder and the integrator are this module's own. The integrator is a classical fixed-step RK4
run on a whole batch of runs at once (numpy arrays over runs), with the valve commands evaluated
at each stage's own time (left limit at the step's end). The caller lays the grid so that every
command edge is on a step boundary (sweep.simulate: h divides T_s for the ideal hold; for the
D/A module h divides t_c and each run's grid starts on the module's phase).

State per run: x, v, p1, p2, xv1, xv2, pS. The spool states move only where that valve's lag is
> 0 (otherwise the spool is the command), the supply only where the pump flow is finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import CubicSpline

FULL_SCALE_COUNTS = 27648
FULL_SCALE_V = 10.0
FRICTION_VELOCITY = 1e-3  # m/s, spec §6 friction
SUPPLY_VOLUME = 0.5e-3  # m³, spec §6 supply_droop
TEE_MARGIN = 0.75  # the largest (C_d W x_v / A_p)² a valve may reach (docs/model.md)


@dataclass(frozen=True)
class Physics:
    """Spec §1 defaults plus every extension at its null value (names: the spec's symbols)."""

    Kv: float = 1.0e-4
    W: float = 5.65e-3
    Cd: float = 0.6
    ps: float = 6.0e6
    rho: float = 900.0
    D: float = 0.060
    d: float = 0.035
    Ls: float = 0.100
    beta: float = 7.0e8
    Bp: float = 300.0
    m: float = 10.0
    V0: float = 5.0e-6
    dp: float = 2.5e-3
    ptr: float = 1.0e4
    Ts: float = 1.0e-3
    # extensions (spec §6 and docs/model.md "The wider catalogue")
    tau: float = 0.0  # both spools' lag
    g2: float = 1.0  # valve 2 flow gain
    xd: float = 0.0  # spool overlap
    Cip: float = 0.0  # cross-piston leakage
    Fc: float = 0.0  # Coulomb friction
    Qp: float = math.inf  # pump flow
    zeta: float = 0.0  # tee loss on the merged flow
    kL: float = 0.0  # external load stiffness
    mL: float = 0.0  # external load mass
    pT: float = 0.0  # return-line back-pressure
    tau2: float = 0.0  # valve 2's extra lag
    alpha: float = 1.0  # the paper variant's confluence coefficient (docs/model.md)
    ideal_tees: bool = False  # spec §3 "dual, no sink flow"
    relief: str = "ideal"  # "ideal" (docs/model.md deviation) or "spec" (q_r = 1e-8 (pS - ps)+)

    def with_(self, **kw) -> "Physics":
        return replace(self, **kw)

    @property
    def A1(self) -> float:
        return math.pi * self.D**2 / 4

    @property
    def A2(self) -> float:
        return math.pi * (self.D**2 - self.d**2) / 4

    @property
    def Ap(self) -> float:
        return math.pi * self.dp**2 / 4


def table_counts(frequency_hz: float, command_pct: float, Ts: float = 1e-3) -> np.ndarray:
    """Spec §5: the INT table, the smallest whole number of periods whose length is whole (≤ 2000)."""
    per = 1.0 / (frequency_hz * Ts)
    for k in range(1, 2001):
        n = k * per
        if abs(n - round(n)) < 1e-9 and round(n) <= 2000:
            break
    else:
        raise ValueError(f"no whole table for {frequency_hz} Hz")
    n_idx = np.arange(round(k * per))
    u = command_pct / 100.0 * FULL_SCALE_V * np.sin(2 * math.pi * frequency_hz * n_idx * Ts)
    return np.clip(np.round(u * FULL_SCALE_COUNTS / FULL_SCALE_V), -FULL_SCALE_COUNTS, FULL_SCALE_COUNTS).astype(int)


def run_samples(frequency_hz: float, periods: int, Ts: float = 1e-3) -> int:
    return int(round(periods / (frequency_hz * Ts)))


class Batch:
    """A batch of runs on one rig (scalar parameters); ``ideal``: per run, the spec's ideal tees."""

    def __init__(self, physics: Physics, ideal: np.ndarray):
        p = self.p = physics
        self.ideal = np.asarray(ideal, dtype=bool)
        self.n = self.ideal.size
        self.any_ideal = bool(self.ideal.any())
        self.all_ideal = bool(self.ideal.all())
        self.A1, self.A2 = p.A1, p.A2
        self.kb = p.rho / (2 * p.Ap**2)
        self.km = (1.0 + p.zeta) * self.kb
        self.orifice = p.Cd * p.W * math.sqrt(2.0 / p.rho)
        self.lag1, self.lag2 = p.tau, p.tau + p.tau2
        self.pump = math.isfinite(p.Qp)
        self.spec_relief = p.relief == "spec"
        self.mass = p.m + p.mL
        if p.relief not in ("ideal", "spec"):
            raise ValueError(f"relief {p.relief!r} is not 'ideal' or 'spec'")
        full = p.Cd * p.W * p.Kv * FULL_SCALE_V * max(1.0, p.g2)
        if full >= p.Ap:
            raise ValueError(f"valve effective area {full:.3g} m² is not below the tee bore's {p.Ap:.3g} m² (spec §3)")
        # docs/model.md "The tee's margin": (C_d W x_v / A_p)² at most 0.75, a quarter of the way
        # from the closed form's singularity at 1
        if (full / p.Ap) ** 2 > TEE_MARGIN:
            raise ValueError(f"tee ratio {(full / p.Ap) ** 2:.3f} is beyond the tee's margin {TEE_MARGIN}")
        if p.pT >= p.ps:
            raise ValueError("the tank pressure must be below the supply pressure")


def initial_state(b: Batch) -> np.ndarray:
    p = b.p
    y = np.zeros((7, b.n))
    y[3] = p.ps / 2
    y[2] = y[3] * b.A2 / b.A1
    y[6] = p.ps
    return y


def rhs(b: Batch, y: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """dy/dt for the batch; u1, u2: valve voltages [V], shape (n,)."""
    p = b.p
    out = np.zeros_like(y)
    x, v, p1r, p2r, xv1, xv2, pS = y
    p1 = np.maximum(p1r, 0.0)
    p2 = np.maximum(p2r, 0.0)
    t1 = p.Kv * u1
    t2 = (p.g2 * p.Kv) * u2
    if b.lag1 > 0:
        s1 = xv1
        out[4] = (t1 - xv1) / b.lag1
    else:
        s1 = t1
    if b.lag2 > 0:
        s2 = xv2
        out[5] = (t2 - xv2) / b.lag2
    else:
        s2 = t2
    if p.xd > 0:
        s1 = np.sign(s1) * np.maximum(np.abs(s1) - p.xd, 0.0)
        s2 = np.sign(s2) * np.maximum(np.abs(s2) - p.xd, 0.0)
    C1 = b.orifice * np.abs(s1)
    C2 = b.orifice * np.abs(s2)
    pos1, pos2 = s1 > 0, s2 > 0  # valve feeds chamber 1 and drains chamber 2 (else the reverse, or shut)
    if b.pump:
        psup = np.minimum(pS, p.ps) if not b.spec_relief else pS
    else:
        psup = p.ps
    ptr2 = p.ptr * p.ptr
    d1 = psup - p1
    d2 = psup - p2
    r1 = d1 / np.sqrt(np.sqrt(d1 * d1 + ptr2))
    r2 = d2 / np.sqrt(np.sqrt(d2 * d2 + ptr2))
    Cf1 = C1 * pos1 + C2 * pos2  # the orifices feeding chamber 1 (= draining chamber 2)
    Cf2 = (C1 + C2) - Cf1
    if not b.all_ideal:  # spec §3 closed form
        sq1 = C1 / np.sqrt(1.0 - b.kb * C1 * C1)
        sq2 = C2 / np.sqrt(1.0 - b.kb * C2 * C2)
        if p.alpha != 1.0:
            # where both valves feed one chamber, each conductance is a C_i with
            # a = 1 - (1 - alpha) * 2 q1 q2 / (q1² + q2²), q_i the lossless tee's branch flows
            same = (pos1 == pos2) & (C1 > 0) & (C2 > 0)
            phi = np.where(same, 2.0 * sq1 * sq2 / np.maximum(sq1 * sq1 + sq2 * sq2, 1e-300), 0.0)
            a = 1.0 - (1.0 - p.alpha) * phi
            sq1 = a * C1 / np.sqrt(1.0 - b.kb * (a * C1) ** 2)
            sq2 = a * C2 / np.sqrt(1.0 - b.kb * (a * C2) ** 2)
        G1 = sq1 * pos1 + sq2 * pos2
        G2 = (sq1 + sq2) - G1
        S1 = G1 * r1 / np.sqrt(1.0 + b.km * G1 * G1)
        S2 = G2 * r2 / np.sqrt(1.0 + b.km * G2 * G2)
        if b.any_ideal:
            S1 = np.where(b.ideal, Cf1 * r1, S1)
            S2 = np.where(b.ideal, Cf2 * r2, S2)
    else:
        S1, S2 = Cf1 * r1, Cf2 * r2
    e1 = p1 - p.pT
    e2 = p2 - p.pT
    q1 = S1 - Cf2 * (e1 / np.sqrt(np.sqrt(e1 * e1 + ptr2)))
    q2 = S2 - Cf1 * (e2 / np.sqrt(np.sqrt(e2 * e2 + ptr2)))
    force = b.A1 * p1 - b.A2 * p2 - p.Bp * v
    if p.Fc > 0:
        force = force - p.Fc * np.tanh(v / FRICTION_VELOCITY)
    if p.kL > 0:
        force = force - p.kL * x
    if p.Cip > 0:
        qL = p.Cip * (p1 - p2)
        q1 = q1 - qL
        q2 = q2 + qL
    out[0] = v
    out[1] = force / b.mass
    dp1 = p.beta / (p.V0 + b.A1 * (p.Ls / 2 + x)) * (q1 - b.A1 * v)
    dp2 = p.beta / (p.V0 + b.A2 * (p.Ls / 2 - x)) * (q2 + b.A2 * v)
    out[2] = dp1
    out[3] = dp2
    if p1r.min() <= 0.0:  # cavitated (the pressures are clipped at 0 after every step)
        out[2] = np.where((p1r <= 0) & (dp1 < 0), 0.0, dp1)
    if p2r.min() <= 0.0:
        out[3] = np.where((p2r <= 0) & (dp2 < 0), 0.0, dp2)
    if b.pump:
        if b.spec_relief:
            out[6] = p.beta / SUPPLY_VOLUME * (p.Qp - S1 - S2 - 1e-8 * np.maximum(pS - p.ps, 0.0))
        else:
            dpS = p.beta / SUPPLY_VOLUME * (p.Qp - S1 - S2)
            out[6] = np.where((pS >= p.ps) & (dpS > 0), 0.0, dpS)
    return out


def _clip(b: Batch, y: np.ndarray) -> np.ndarray:
    np.maximum(y[2:4], 0.0, out=y[2:4])
    if b.pump and not b.spec_relief:
        np.minimum(y[6], b.p.ps, out=y[6])
    return y


@dataclass
class Trajectory:
    """Samples of x, v and a = dv/dt for every run on its own grid t[:, i] = t0_i + k h (shape (steps + 1, n))."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    end_stop: np.ndarray  # per run: |x| reached L_s/2 inside its own duration


def integrate(b: Batch, command, steps: int, h: float, durations: np.ndarray, t0: np.ndarray | None = None) -> Trajectory:
    """RK4 over ``steps`` steps of ``h``; ``command(k, c) -> (u1, u2)``: the voltages at stage
    position c ∈ {0, 1, 2} (start, middle, left limit of the end) of step k, each shape (n,).
    ``t0``: per run, where its grid starts (≥ 0; the rig is at rest before, valves shut)."""
    y = initial_state(b)
    n = y.shape[1]
    xs = np.empty((steps + 1, n))
    vs = np.empty((steps + 1, n))
    xs[0], vs[0] = y[0], y[1]
    half = 0.5 * h
    sixth = h / 6.0
    for k in range(steps):
        u0, um, ue = command(k, 0), command(k, 1), command(k, 2)
        k1 = rhs(b, y, *u0)
        k2 = rhs(b, _clip(b, y + half * k1), *um)
        k3 = rhs(b, _clip(b, y + half * k2), *um)
        k4 = rhs(b, _clip(b, y + h * k3), *ue)
        y = _clip(b, y + sixth * (k1 + 2.0 * (k2 + k3) + k4))
        xs[k + 1], vs[k + 1] = y[0], y[1]
    # a = dv/dt of the integrated velocity (cubic spline): f(y_k) itself carries an O(h^2) error in
    # the pressures' fast mode that the small net force magnifies (2 % of harmonic 1 at 5 substeps)
    grid_t = np.arange(steps + 1) * h
    acc = CubicSpline(grid_t, vs, axis=0).derivative()(grid_t)
    start = np.zeros(n) if t0 is None else np.asarray(t0, dtype=float)
    t = start[None, :] + (np.arange(steps + 1) * h)[:, None]
    inside = t <= durations[None, :] + 1e-12
    end_stop = np.any((np.abs(xs) >= b.p.Ls / 2) & inside, axis=0)
    return Trajectory(t, xs, vs, acc, end_stop)


def substeps_for(p: Physics, base: int = 5) -> int:
    """Substeps per PLC period: ``base`` for the baseline (5: within 5e-6 of the golden harmonic 1),
    more where friction or a short spool lag is stiff (|lambda| h <= 2, inside RK4's stability)."""
    lam = 0.0
    if p.Fc > 0:
        lam = max(lam, p.Fc / (FRICTION_VELOCITY * (p.m + p.mL)))
    for lag in (p.tau, p.tau + p.tau2):
        if lag > 0:
            lam = max(lam, 1.0 / lag)
    return max(base, math.ceil(lam * p.Ts / 2.0))
