"""The compiled hot loop: right-hand side and fixed-step RK4 (spec model.md §2–4, §6).

Everything here works on flat float64 arrays so that numba compiles it once.
State vector (11): x, v, p1, p2, x_v1, x_v2, p_S, the void volumes V_c1, V_c2 of
the chambers (cavitation, docs/model.md), and two records the integrator keeps
but does not integrate: the time the run spent with a void in either chamber
and the largest void volume. A spool state is used
only when that valve's lag is > 0 (valve_dynamics, valve2_lag) and p_S only
when the pump flow is finite (supply_droop); otherwise they stay at their
initial values and the baseline equations run unchanged. The external load
(k_L, m_L) and the tank pressure p_T enter so that their null value 0 gives
the baseline's floating-point operations exactly.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# Parameter vector layout.
P_KV, P_W, P_CD, P_PS, P_RHO, P_A1, P_A2, P_LS, P_BETA, P_BP, P_M, P_V0, P_AP, P_PTR, P_TS = range(15)
P_TAU, P_G2, P_XD, P_CIP, P_FC, P_QP, P_VS, P_ZETA = range(15, 23)
# Derived constants, filled in by rig.model.simulate.param_vector so the
# right-hand side does not recompute them at every call.
P_KOR, P_KB, P_KM = range(23, 26)  # C_d W sqrt(2/rho); rho/(2 A_p^2); (1 + zeta) k_b
# The wider catalogue (docs/model.md): load stiffness, moving mass m + m_L (derived),
# tank pressure, valve 2's spool lag tau + tau_2 (derived).
P_KL, P_MTOT, P_PT, P_TAU2 = range(26, 30)
# The paper variant's confluence coefficient alpha, the outflow tee loss
# zeta_d, a gas accumulator on the supply (volume, precharge), and the spec's
# cavitation clip (1.0) instead of the oil-conserving void volume (0.0).
P_ALPHA, P_ZD, P_VA, P_PA0, P_CLIP = range(30, 35)
N_PARAMS = 35
N_DYN = 9  # integrated states
N_STATE = 11
X, V, P1, P2, XV1, XV2, PSUP, VOID1, VOID2 = range(9)
CAV_TIME, VOID_MAX = 9, 10  # records, not integrated
ATMOSPHERE = 1.0e5  # [Pa], gauge -> absolute for the accumulator's gas
ACCUMULATOR_N = 1.4  # polytropic exponent of the accumulator's nitrogen (adiabatic at 5-50 Hz)

COUNTS_TO_VOLTS = 10.0 / 27648.0
FRICTION_VELOCITY = 1e-3  # F_f = F_c tanh(v / 1 mm/s)

# Kernel status codes.
OK = 0
END_STOP = 1
NOT_FINITE = 2


@nb.njit(cache=True, inline="always")
def _reg_root(dp, p_tr):
    """Modelica regRoot: dp / (dp^2 + p_tr^2)^(1/4)."""
    return dp / math.sqrt(math.sqrt(dp * dp + p_tr * p_tr))


@nb.njit(cache=True, inline="always")
def _opening(xv, xd):
    """Effective spool opening with overlap x_d (x_d = 0 gives xv itself)."""
    if xd == 0.0:
        return xv
    a = abs(xv) - xd
    if a <= 0.0:
        return 0.0
    return a if xv > 0.0 else -a


@nb.njit(cache=True, inline="always")
def _feed(ca, cb, dp, kb, km, p_tr, ideal, alpha):
    """Merged flow S into a chamber from feeding valves with conductances ca, cb (0 = not feeding)."""
    if ca == 0.0 and cb == 0.0:
        return 0.0
    r = _reg_root(dp, p_tr)
    if ideal:
        return (ca + cb) * r
    if alpha != 1.0 and ca != 0.0 and cb != 0.0:
        # The paper variant (docs/model.md): where two jets merge, each loses
        # 1/alpha_eff^2 - 1 times its own orifice drop, i.e. C_i -> alpha_eff C_i. The loss
        # acts through the split of the lossless tee's branch flows q_i ~ sqrt(g_i):
        # phi = 2 q_a q_b / (q_a^2 + q_b^2) is 1 at equal flows (alpha_eff = alpha exactly) and
        # vanishes with the second jet (alpha_eff -> 1), so opening valve 2 never lowers S.
        qa = math.sqrt(ca * ca / (1.0 - kb * ca * ca))
        qb = math.sqrt(cb * cb / (1.0 - kb * cb * cb))
        d = qa - qb
        a_eff = alpha + (1.0 - alpha) * (d * d / (qa * qa + qb * qb))  # 1 - phi = (q_a - q_b)^2/(q_a^2 + q_b^2)
        ca = a_eff * ca
        cb = a_eff * cb
    # Sink flow at the tee (spec §3): S = G r / sqrt(1 + k_m G^2), G = sum sqrt(g_i).
    g_sum = 0.0
    if ca != 0.0:
        g_sum += math.sqrt(ca * ca / (1.0 - kb * ca * ca))
    if cb != 0.0:
        g_sum += math.sqrt(cb * cb / (1.0 - kb * cb * cb))
    return g_sum * r / math.sqrt(1.0 + km * g_sum * g_sum)


@nb.njit(cache=True, nogil=True)
def rhs(s, u1, u2, P, ideal, ds):
    """ds = f(s) for held valve voltages u1, u2. Returns the piston acceleration."""
    kv = P[P_KV]
    a1 = P[P_A1]
    a2 = P[P_A2]
    beta = P[P_BETA]
    tau = P[P_TAU]
    tau2 = P[P_TAU2]
    p_tr = P[P_PTR]

    x = s[X]
    v = s[V]
    p1 = s[P1] if s[P1] > 0.0 else 0.0
    p2 = s[P2] if s[P2] > 0.0 else 0.0

    # Spool openings: algebraic in the baseline, first-order lag with valve_dynamics
    # (valve 1: tau, valve 2: tau + tau_2).
    if tau > 0.0:
        xv1 = s[XV1]
        ds[XV1] = (kv * u1 - xv1) / tau
    else:
        xv1 = kv * u1
        ds[XV1] = 0.0
    if tau2 > 0.0:
        xv2 = s[XV2]
        ds[XV2] = (P[P_G2] * kv * u2 - xv2) / tau2
    else:
        xv2 = P[P_G2] * kv * u2
        ds[XV2] = 0.0
    e1 = _opening(xv1, P[P_XD])
    e2 = _opening(xv2, P[P_XD])

    stiff_supply = math.isinf(P[P_QP])
    if stiff_supply:
        p_sup = P[P_PS]
    else:
        # An ideal relief valve holds p_S at or below its setting p_s (docs/model.md).
        p_sup = s[PSUP] if s[PSUP] > 0.0 else 0.0
        if p_sup > P[P_PS]:
            p_sup = P[P_PS]

    k_or = P[P_KOR]
    c1 = k_or * abs(e1)
    c2 = k_or * abs(e2)
    kb = P[P_KB]
    km = P[P_KM]

    # Which valve feeds which chamber: e > 0 is P->A (chamber 1), B->T.
    f1a = c1 if e1 > 0.0 else 0.0
    f1b = c2 if e2 > 0.0 else 0.0
    f2a = c1 if e1 < 0.0 else 0.0
    f2b = c2 if e2 < 0.0 else 0.0
    alpha = P[P_ALPHA]
    s1 = _feed(f1a, f1b, p_sup - p1, kb, km, p_tr, ideal, alpha)
    s2 = _feed(f2a, f2b, p_sup - p2, kb, km, p_tr, ideal, alpha)
    # Draining branches: chamber 1 drains through valves with e < 0, chamber 2 through
    # e > 0, against the tank (return-line) pressure p_T (0 in the baseline: p - 0.0 == p).
    p_t = P[P_PT]
    d1 = (f2a + f2b) * _reg_root(p1 - p_t, p_tr)
    d2 = (f1a + f1b) * _reg_root(p2 - p_t, p_tr)
    zd = P[P_ZD]
    if zd != 0.0 and not ideal:
        # Outflow tee loss zeta_d k_b S_out^2 on the main pipe's head (docs/model.md):
        # S_out = G r / sqrt(1 + zeta_d k_b G^2), G the sum of the draining conductances.
        d1 = d1 / math.sqrt(1.0 + zd * kb * (f2a + f2b) * (f2a + f2b))
        d2 = d2 / math.sqrt(1.0 + zd * kb * (f1a + f1b) * (f1a + f1b))
    q1 = s1 - d1
    q2 = s2 - d2

    qL = P[P_CIP] * (p1 - p2)
    v1 = P[P_V0] + a1 * (0.5 * P[P_LS] + x)
    v2 = P[P_V0] + a2 * (0.5 * P[P_LS] - x)
    n1 = q1 - a1 * v - qL  # net oil inflow of each chamber [m^3/s]
    n2 = q2 + a2 * v + qL
    dp1 = beta / v1 * n1
    dp2 = beta / v2 * n2
    # Cavitation: a chamber at 0 Pa cannot fall further. The spec's clip (P_CLIP = 1)
    # stops there and so forgets the oil that left; by default the missing oil is a
    # void volume V_c that the net inflow must fill before the pressure rises again.
    clip = P[P_CLIP] != 0.0
    if (s[VOID1] > 0.0 and not clip) or (s[P1] <= 0.0 and dp1 < 0.0):
        dp1 = 0.0
        ds[VOID1] = 0.0 if clip else -n1
    else:
        ds[VOID1] = 0.0
    if (s[VOID2] > 0.0 and not clip) or (s[P2] <= 0.0 and dp2 < 0.0):
        dp2 = 0.0
        ds[VOID2] = 0.0 if clip else -n2
    else:
        ds[VOID2] = 0.0

    ff = P[P_FC] * math.tanh(v / FRICTION_VELOCITY) if P[P_FC] != 0.0 else 0.0
    force = a1 * p1 - a2 * p2 - P[P_BP] * v - ff
    if P[P_KL] != 0.0:
        force -= P[P_KL] * x  # external load F_L = k_L x (a specimen clamped at mid-stroke)
    acc = force / P[P_MTOT]  # m + m_L; m + 0.0 is m exactly

    ds[X] = v
    ds[V] = acc
    ds[P1] = dp1
    ds[P2] = dp2
    if stiff_supply:
        ds[PSUP] = 0.0
    else:
        # The relief passes whatever the pump delivers beyond the demand once p_S
        # reaches p_s: p_S cannot rise above p_s (clipped after every step, like
        # the chamber pressures at 0), so a pump larger than the demand is the baseline.
        if P[P_VA] > 0.0 and p_sup > P[P_PA0]:
            # A gas accumulator (volume V_a, precharge p_0) beside the oil volume V_s:
            # compliance V_s/beta + V_gas/(n p_abs), V_gas = V_a (p0_abs/p_abs)^(1/n).
            pabs = p_sup + ATMOSPHERE
            vgas = P[P_VA] * (((P[P_PA0] + ATMOSPHERE) / pabs) ** (1.0 / ACCUMULATOR_N))
            dps = (P[P_QP] - (s1 + s2)) / (P[P_VS] / beta + vgas / (ACCUMULATOR_N * pabs))
        else:
            dps = beta / P[P_VS] * (P[P_QP] - (s1 + s2))
        if s[PSUP] >= P[P_PS] and dps > 0.0:
            dps = 0.0
        ds[PSUP] = dps
    return acc


@nb.njit(cache=True, inline="always")
def _settle_chamber(p, void, vol, beta, clip):
    """(p, void) of one chamber after a step: the oil's compression volume p V/beta less the
    void, e, is what the step conserved; e >= 0 is pressure, e < 0 a void at 0 Pa.
    With the spec's clip a negative pressure is simply set to 0."""
    if clip:
        return (p if p > 0.0 else 0.0), 0.0
    if void == 0.0 and p > 0.0:
        return p, 0.0
    e = p * vol / beta - void
    if e >= 0.0:
        return e * beta / vol, 0.0
    return 0.0, -e


@nb.njit(cache=True, nogil=True)
def _cavitation(state, P, h):
    """After a step that left a chamber at or below 0 Pa or with a void: settle both
    chambers (``_settle_chamber``) and keep the cavitation records."""
    beta = P[P_BETA]
    clip = P[P_CLIP] != 0.0
    v1 = P[P_V0] + P[P_A1] * (0.5 * P[P_LS] + state[X])
    v2 = P[P_V0] + P[P_A2] * (0.5 * P[P_LS] - state[X])
    state[P1], state[VOID1] = _settle_chamber(state[P1], state[VOID1], v1, beta, clip)
    state[P2], state[VOID2] = _settle_chamber(state[P2], state[VOID2], v2, beta, clip)
    if state[P1] <= 0.0 or state[P2] <= 0.0:
        state[CAV_TIME] += h
    void = state[VOID1] + state[VOID2]
    if void > state[VOID_MAX]:
        state[VOID_MAX] = void


@nb.njit(cache=True, inline="always")
def _record(rec, row, state, acc, ncol):
    rec[row, 0] = state[X]
    if ncol >= 4:
        rec[row, 1] = state[V]
        rec[row, 2] = state[P1]
        rec[row, 3] = state[P2]
    if ncol >= 5:
        rec[row, 4] = acc


@nb.njit(cache=True, nogil=True)
def integrate(state, u1c, u2c, P, ideal, substeps, rec):
    """Advance ``state`` in place over len(u1c) PLC samples, RK4 with ``substeps`` per sample.

    u1c, u2c: INT counts held for one PLC period each (zero-order hold).
    rec: (len(u1c) * substeps + 1, ncol) array receiving x, v, p1, p2 and the
    acceleration at every substep boundary, row 0 being the initial state.
    With ncol < 5 only the first ncol of those are written, and the extra
    right-hand-side evaluation for the acceleration is skipped.
    Returns a status code (OK, END_STOP, NOT_FINITE) and the number of rows written.
    """
    n = u1c.shape[0]
    h = P[P_TS] / substeps
    half_stroke = 0.5 * P[P_LS]
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    tmp = np.empty(N_STATE)
    u1 = u1c[0] * COUNTS_TO_VOLTS if n > 0 else 0.0
    u2 = u2c[0] * COUNTS_TO_VOLTS if n > 0 else 0.0
    ncol = rec.shape[1]
    acc = rhs(state, u1, u2, P, ideal, k1)
    _record(rec, 0, state, acc, ncol)
    row = 1
    for i in range(n):
        u1 = u1c[i] * COUNTS_TO_VOLTS
        u2 = u2c[i] * COUNTS_TO_VOLTS
        for _ in range(substeps):
            rhs(state, u1, u2, P, ideal, k1)
            for j in range(N_DYN):
                tmp[j] = state[j] + 0.5 * h * k1[j]
            rhs(tmp, u1, u2, P, ideal, k2)
            for j in range(N_DYN):
                tmp[j] = state[j] + 0.5 * h * k2[j]
            rhs(tmp, u1, u2, P, ideal, k3)
            for j in range(N_DYN):
                tmp[j] = state[j] + h * k3[j]
            rhs(tmp, u1, u2, P, ideal, k4)
            for j in range(N_DYN):
                state[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            if state[P1] <= 0.0 or state[P2] <= 0.0 or state[VOID1] != 0.0 or state[VOID2] != 0.0:
                _cavitation(state, P, h)
            if state[PSUP] < 0.0:
                state[PSUP] = 0.0
            elif state[PSUP] > P[P_PS]:
                state[PSUP] = P[P_PS]
            # The acceleration recorded at a boundary uses the command of the
            # sample just finished (the acceleration itself is continuous).
            if ncol >= 5:
                acc = rhs(state, u1, u2, P, ideal, tmp)
            _record(rec, row, state, acc, ncol)
            row += 1
            if not (math.isfinite(state[X]) and math.isfinite(state[P1]) and math.isfinite(state[P2])):
                return NOT_FINITE, row
            if abs(state[X]) >= half_stroke:
                return END_STOP, row
    return OK, row


@nb.njit(cache=True, parallel=True, nogil=True)
def integrate_batch(states, u1c, u2c, lengths, P, ideal, substeps, rec, status, rows, workers):
    """Run many independent runs in parallel threads.

    states: (R, N_STATE); u1c, u2c: (R, Lmax) counts padded; lengths: (R,) samples;
    P: (R, N_PARAMS); ideal: (R,) bool; rec: (R, Lmax*substeps+1, ncol).
    prange splits its range into equal contiguous chunks, and a sweep's runs
    come ordered by frequency, so one thread would get all the long
    low-frequency runs. Instead each of ``workers`` (numba's thread count)
    takes every n-th run of the runs sorted by length, longest first: a
    balanced share whatever the order.
    """
    n_runs = states.shape[0]
    order = np.argsort(-lengths)
    workers = max(1, min(workers, n_runs))
    for w in nb.prange(workers):
        for j in range(w, n_runs, workers):
            r = order[j]
            n = lengths[r]
            st, nr = integrate(states[r], u1c[r, :n], u2c[r, :n], P[r], ideal[r], substeps, rec[r])
            status[r] = st
            rows[r] = nr
