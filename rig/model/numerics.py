"""How finely to integrate a parameter set: RK4 substeps per PLC sample.

The kernel is fixed-step RK4, aligned with the zero-order hold of the PLC
outputs. Its step h = T_s / n must resolve the fastest mode of the system, and
some extensions make that mode very fast:

- friction F_c tanh(v / v_f): a velocity decay rate F_c / ((m + m_L) v_f),
  1e5 1/s at 1 kN (RK4 is stable only for F_c < 2.8 (m + m_L) v_f / h);
- a spool lag tau (and tau + tau_2 for valve 2): rate 1/tau;
- viscous damping B_p / (m + m_L);
- the oil column: the hydraulic natural frequency sqrt(k_h / (m + m_L)),
  k_h = beta_e (A1^2/V1 + A2^2/V2) + k_L at mid-stroke (2.5e3 rad/s at the defaults);
- the supply volume (supply_droop): beta_e / V_s times the valves' largest
  flow-pressure slope C_max / sqrt(p_tr); the chambers: beta_e / V times 2 C_ip;
- a chamber whose open valve sees Delta p -> 0 (the chamber cavitates and drains
  towards the tank, or the supply droops to the chamber pressure):
  beta_e / V times the regularised orifice's steepest slope C_max (1 + g2) / sqrt(p_tr),
  2.3e4 1/s at the defaults.

Not covered: a much smaller orifice_transition or dead_volume than the spec's
(neither is a diagnosis cause); the rates are at mid-stroke, so a run that
nears the end stop is integrated with the mid-stroke step.

``substeps_for`` returns the smallest n that keeps every one of these rates
times h below a fraction of RK4's stability limit, chosen so that harmonic 1
is within 0.01 % in amplitude and 0.01 deg in phase of a run with 4x the
substeps (tests/unit/test_model_numerics.py sweeps friction to 1 kN and the spool
lag down to its smallest allowed value). It never returns fewer than
``DEFAULT_SUBSTEPS`` (10), which is what the baseline gets, so the baseline and
the golden tests run exactly as before.
"""

from __future__ import annotations

import math

from rig.errors import SimulationError
from rig.model import kernel as K
from rig.model.params import RigParams

DEFAULT_SUBSTEPS = 10
MAX_SUBSTEPS = 2000  # 0.5 us steps; beyond this a parameter set is rejected as too stiff

# Largest |rate| * h per kind of mode (RK4's stability limit is 2.79 on the
# real axis and 2.83 on the imaginary one), from the convergence sweep of
# tests/unit/test_model_numerics.py against runs with 4x the substeps:
# - DECAY_STEP (friction, viscous damping, supply, chamber): the tanh friction
#   saturates, so 2.0 is accurate (1 kN: 50 substeps, 2e-5 %; 5 kN: 250, 8e-6 %);
# - SPOOL_STEP: the spool lag is linear and its error in the flow grows fast
#   above 1 (tau = 30 us at lambda h = 1.67: 0.016 %, too much; at 1.0: 0.001 %);
# - OSCILLATION_STEP: the oil column at omega_h h = 1 (a 1 kg piston, or
#   beta_e = 3e9 Pa with k_L = 1e8 N/m) stays within 0.004 %; the baseline's 0.25
#   is far inside.
DECAY_STEP = 2.0
SPOOL_STEP = 1.0
OSCILLATION_STEP = 1.0
# - ORIFICE_STEP: the chamber through an open orifice at Delta p -> 0 is a decay
#   that lasts only while Delta p < p_tr; 2.5 (inside RK4's 2.79) keeps the
#   defaults' 10 substeps (lambda h = 2.3) and holds 0.01 % at every range corner
#   (docs/model.md, "Convergence at the corners").
ORIFICE_STEP = 2.5


def stiff_rates(p: RigParams) -> dict[str, float]:
    """The fastest rates [1/s] of each kind (0 where the effect is off)."""
    m = p.mass + p.load_mass
    rates = {
        "friction": p.coulomb_friction / (m * K.FRICTION_VELOCITY),
        "viscous_damping": p.viscous_damping / m,
        "spool": 0.0,
        "hydraulic": 0.0,
        "supply": 0.0,
        "chamber": 0.0,
        "orifice": 0.0,
    }
    lags = [t for t in (p.valve_time_constant, p.valve_time_constant + p.valve2_lag) if t > 0]
    if lags:
        rates["spool"] = 1.0 / min(lags)
    v1 = p.dead_volume + p.cap_area * p.stroke / 2
    v2 = p.dead_volume + p.rod_area * p.stroke / 2
    k_h = p.bulk_modulus * (p.cap_area**2 / v1 + p.rod_area**2 / v2) + p.load_stiffness
    rates["hydraulic"] = math.sqrt(k_h / m)
    # The valves' largest flow-pressure slope: both fully open at the regularised
    # orifice's steepest point (dr/dp = 1/sqrt(p_tr) at dp = 0).
    c_max = p.discharge_coefficient * p.area_gradient * math.sqrt(2 / p.density) * p.valve_gain * 10.0
    slope = c_max * (1.0 + p.valve2_gain_ratio) / math.sqrt(p.orifice_transition)
    # The chambers' own pressure rate: leakage, and an open orifice at Delta p -> 0
    # (reached when a chamber cavitates or the supply droops to the chamber pressure).
    rates["chamber"] = p.bulk_modulus / min(v1, v2) * 2 * p.leakage_coefficient
    rates["orifice"] = p.bulk_modulus / min(v1, v2) * slope
    if math.isfinite(p.pump_flow):
        rates["supply"] = p.bulk_modulus / p.supply_volume * slope
    return rates


def substeps_for(p: RigParams) -> int:
    """RK4 substeps per PLC sample for ``p`` (at least DEFAULT_SUBSTEPS); see the module text."""
    r = stiff_rates(p)
    need = max(
        r["friction"] * p.plc_period / DECAY_STEP,
        r["viscous_damping"] * p.plc_period / DECAY_STEP,
        r["supply"] * p.plc_period / DECAY_STEP,
        r["chamber"] * p.plc_period / DECAY_STEP,
        r["orifice"] * p.plc_period / ORIFICE_STEP,
        r["spool"] * p.plc_period / SPOOL_STEP,
        r["hydraulic"] * p.plc_period / OSCILLATION_STEP,
    )
    if not need <= MAX_SUBSTEPS:  # also NaN or inf (a 1e-300 volume): math.ceil(inf) would raise OverflowError
        worst = max(r, key=lambda k: r[k] if math.isfinite(r[k]) else math.inf)
        # never a 300-digit count: the rate and the substeps in 3 significant digits
        raise SimulationError(
            f"the parameters are too stiff to integrate: the {worst} rate {r[worst]:.3g} 1/s would need "
            f"{need:.3g} RK4 substeps per PLC sample (at most {MAX_SUBSTEPS})"
        )
    return max(DEFAULT_SUBSTEPS, math.ceil(need - 1e-9))
