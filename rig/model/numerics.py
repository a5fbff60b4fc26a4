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
  flow-pressure slope C_max / sqrt(p_tr).

``substeps_for`` returns the smallest n that keeps every one of these rates
times h below a fraction of RK4's stability limit, chosen so that harmonic 1
is within 0.01 % in amplitude and 0.01 deg in phase of a run with 4x the
substeps (tests/test_model_numerics.py sweeps friction to 1 kN and the spool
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
# real axis and 2.83 on the imaginary one). DECAY_STEP and SPOOL_STEP are set
# by tests/test_model_numerics.py's accuracy sweep; OSCILLATION_STEP is the
# baseline's own omega_h * h at 10 substeps (2.51 rad/ms * 0.1 ms), rounded up,
# so that stiffer oil, a lighter piston or a specimen spring get proportionally
# more substeps than the validated baseline.
DECAY_STEP = 0.5
SPOOL_STEP = 0.5
OSCILLATION_STEP = 0.26


def stiff_rates(p: RigParams) -> dict[str, float]:
    """The fastest rates [1/s] of each kind (0 where the effect is off)."""
    m = p.mass + p.load_mass
    rates = {
        "friction": p.coulomb_friction / (m * K.FRICTION_VELOCITY),
        "viscous_damping": p.viscous_damping / m,
        "spool": 0.0,
        "hydraulic": 0.0,
        "supply": 0.0,
    }
    lags = [t for t in (p.valve_time_constant, p.valve_time_constant + p.valve2_lag) if t > 0]
    if lags:
        rates["spool"] = 1.0 / min(lags)
    v1 = p.dead_volume + p.cap_area * p.stroke / 2
    v2 = p.dead_volume + p.rod_area * p.stroke / 2
    k_h = p.bulk_modulus * (p.cap_area**2 / v1 + p.rod_area**2 / v2) + p.load_stiffness
    rates["hydraulic"] = math.sqrt(k_h / m)
    if math.isfinite(p.pump_flow):
        c_max = p.discharge_coefficient * p.area_gradient * math.sqrt(2 / p.density) * p.valve_gain * 10.0
        slope = c_max * (1.0 + p.valve2_gain_ratio) / math.sqrt(p.orifice_transition)
        rates["supply"] = p.bulk_modulus / p.supply_volume * slope
    return rates


def substeps_for(p: RigParams) -> int:
    """RK4 substeps per PLC sample for ``p`` (at least DEFAULT_SUBSTEPS); see the module text."""
    r = stiff_rates(p)
    need = max(
        r["friction"] * p.plc_period / DECAY_STEP,
        r["viscous_damping"] * p.plc_period / DECAY_STEP,
        r["supply"] * p.plc_period / DECAY_STEP,
        r["spool"] * p.plc_period / SPOOL_STEP,
        r["hydraulic"] * p.plc_period / OSCILLATION_STEP,
    )
    n = max(DEFAULT_SUBSTEPS, math.ceil(need - 1e-9))
    if n > MAX_SUBSTEPS:
        worst = max(r, key=lambda k: r[k])
        raise SimulationError(
            f"the parameters are too stiff to integrate: the {worst} rate {r[worst]:.3g} 1/s would need "
            f"{n} RK4 substeps per PLC sample (at most {MAX_SUBSTEPS})"
        )
    return n
