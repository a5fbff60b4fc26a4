"""A straightforward scipy ``solve_ivp`` implementation of the same equations (spec §2–4).

Written only as the speed baseline for ``make bench``: plain Python and
numpy, no compilation, one ``solve_ivp`` call per PLC sample so the
zero-order hold is exact. It shares no code with rig.model's kernel except
the parameter object, so it also cross-checks the kernel's physics.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from rig.model.params import RigParams


def _r(dp, p_tr):
    return dp / (dp * dp + p_tr * p_tr) ** 0.25


def make_rhs(p: RigParams, ideal: bool):
    a1, a2, ap = p.cap_area, p.rod_area, p.tee_area
    kb = p.density / (2 * ap * ap)
    k_or = p.discharge_coefficient * p.area_gradient * math.sqrt(2 / p.density)

    def rhs(t, s, u1, u2):
        x, v, p1, p2 = s
        p1c, p2c = max(p1, 0.0), max(p2, 0.0)
        flows = {1: 0.0, 2: 0.0}
        feeders = {1: [], 2: []}
        for u in (u1, u2):
            xv = p.valve_gain * u
            c = k_or * abs(xv)
            if xv > 0:
                feeders[1].append(c)
                flows[2] -= c * _r(p2c - 0.0, p.orifice_transition)
            elif xv < 0:
                feeders[2].append(c)
                flows[1] -= c * _r(p1c - 0.0, p.orifice_transition)
        for j, pj in ((1, p1c), (2, p2c)):
            cs = feeders[j]
            if not cs:
                continue
            dp = p.supply_pressure - pj
            if ideal:
                flows[j] += sum(cs) * _r(dp, p.orifice_transition)
            else:
                g = sum(math.sqrt(c * c / (1 - kb * c * c)) for c in cs)
                flows[j] += g * _r(dp, p.orifice_transition) / math.sqrt(1 + kb * g * g)
        v1 = p.dead_volume + a1 * (p.stroke / 2 + x)
        v2 = p.dead_volume + a2 * (p.stroke / 2 - x)
        dp1 = p.bulk_modulus / v1 * (flows[1] - a1 * v)
        dp2 = p.bulk_modulus / v2 * (flows[2] + a2 * v)
        if p1 <= 0 and dp1 < 0:
            dp1 = 0.0
        if p2 <= 0 and dp2 < 0:
            dp2 = 0.0
        acc = (a1 * p1c - a2 * p2c - p.viscous_damping * v) / p.mass
        return [v, acc, dp1, dp2]

    return rhs


def simulate(p: RigParams, u1_counts, u2_counts, ideal=False, rtol=1e-9, atol=None, record_per_sample=10):
    """Baseline run; returns (t, x) at ``record_per_sample`` points per PLC sample."""
    rhs = make_rhs(p, ideal)
    s = np.array([0.0, 0.0, p.supply_pressure / 2 * p.rod_area / p.cap_area, p.supply_pressure / 2])
    if atol is None:
        atol = np.array([1e-12, 1e-9, 1e-3, 1e-3])
    ts, xs = [0.0], [0.0]
    ts_ = p.plc_period
    frac = np.arange(1, record_per_sample + 1) / record_per_sample
    for i, (n1, n2) in enumerate(zip(u1_counts, u2_counts)):
        t0 = i * ts_
        u1, u2 = int(n1) * 10 / 27648, int(n2) * 10 / 27648
        sol = solve_ivp(rhs, (t0, t0 + ts_), s, method="RK45", rtol=rtol, atol=atol,
                        t_eval=t0 + frac * ts_, args=(u1, u2))
        s = sol.y[:, -1].copy()
        s[2] = max(s[2], 0.0)
        s[3] = max(s[3], 0.0)
        ts.extend(sol.t)
        xs.extend(sol.y[0])
    return np.array(ts), np.array(xs)
