"""The tee (issue 30): its margin, the outflow loss, the paper variant's confluence coefficient
and the supply accumulator, each checked against its equation in docs/model.md."""

import math

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.model import kernel as K
from rig.model import load_params, make_params, run_spec, simulate_batch
from rig.model.params import TEE_EPS_MAX
from rig.model.simulate import param_vector

BASE = load_params()


def _rhs(p, state_updates, u1, u2):
    s = np.zeros(K.N_STATE)
    s[K.P1], s[K.P2], s[K.PSUP] = 2e6, 3e6, p.supply_pressure
    for k, v in state_updates.items():
        s[k] = v
    ds = np.zeros(K.N_STATE)
    K.rhs(s, u1, u2, param_vector(p), False, ds)
    return s, ds


def _chamber_flow(p, s, ds, j):
    """Net valve flow into chamber j at v = 0 from dp_j/dt = beta/V_j q_j."""
    v = p.dead_volume + (p.cap_area if j == 1 else p.rod_area) * p.stroke / 2
    return ds[K.P1 if j == 1 else K.P2] * v / p.bulk_modulus


def test_tee_margin_admits_valve_spread_and_refuses_near_the_singularity():
    # The closed form's g = C^2/(1 - eps) is singular at eps = 1; the bound 0.75 keeps the error
    # amplification d ln sqrt(g) / d ln C = 1/(1 - eps) at most 4 and admits what one valve type
    # spreads by (each alone at the defaults, eps = 0.477): g2 0.85-1.15, K_v and the bore +-10 %.
    assert BASE.tee_epsilon == pytest.approx(0.477, abs=1e-3)
    assert TEE_EPS_MAX == 0.75 and 1 / (1 - TEE_EPS_MAX) == 4
    for changes in ({"valve2_gain_ratio": 0.85}, {"valve2_gain_ratio": 1.15}, {"valve_gain": 0.9e-4},
                    {"valve_gain": 1.1e-4}, {"tee_bore": 2.25e-3}, {"tee_bore": 2.75e-3}):
        assert make_params(changes).tee_epsilon <= TEE_EPS_MAX, changes
    assert make_params({"valve2_gain_ratio": 1.15}).tee_epsilon == pytest.approx(0.631, abs=1e-3)
    assert make_params({"tee_bore": 2.25e-3}).tee_epsilon == pytest.approx(0.727, abs=1e-3)
    # Refused with the reason: past 0.75, on the way to the singularity at 1.
    with pytest.raises(ConfigError, match=r"eps = .*0\.78.*margin 0\.75.*singular at eps = 1"):
        make_params({"valve2_gain_ratio": 1.28})
    with pytest.raises(ConfigError, match="margin"):
        make_params({"tee_bore": 2.2e-3})
    with pytest.raises(ConfigError, match="margin"):  # two spreads together can pass it
        make_params({"valve2_gain_ratio": 1.15, "tee_bore": 2.25e-3})


def test_outflow_tee_loss_follows_its_bernoulli_equation():
    # Single mode, valve 1 at +10 V: chamber 2 drains through valve 1 alone.
    zd = 2.0
    p = BASE.with_updates(drain_junction_loss=zd)
    s, ds = _rhs(p, {}, 10.0, 0.0)
    q_out = -_chamber_flow(p, s, ds, 2)
    c = p.discharge_coefficient * p.area_gradient * p.valve_gain * 10 * math.sqrt(2 / p.density)
    kb = p.density / (2 * p.tee_area**2)
    # p2 - p_T = zeta_d k_b S^2 + (S/C)^2 (the orifice's drop; regularisation negligible at 3 MPa)
    assert s[K.P2] == pytest.approx(zd * kb * q_out**2 + (q_out / c) ** 2, rel=1e-4)
    _, ds0 = _rhs(BASE, {}, 10.0, 0.0)
    assert q_out < -_chamber_flow(BASE, s, ds0, 2)  # the loss lowers the outflow


def test_confluence_coefficient_scales_each_feeding_valve():
    # A tee bore so wide that the Bernoulli term vanishes: S = alpha (C1 + C2) sqrt(p_s - p1).
    a = 0.8
    p = BASE.with_updates(confluence_coefficient=a, tee_bore=0.05)
    s, ds = _rhs(p, {}, 5.0, 5.0)
    c = p.discharge_coefficient * p.area_gradient * p.valve_gain * 5 * math.sqrt(2 / p.density)
    dp = p.supply_pressure - s[K.P1]
    assert _chamber_flow(p, s, ds, 1) == pytest.approx(a * 2 * c * dp / (dp**2 + p.orifice_transition**2) ** 0.25, rel=1e-6)
    # One feeding valve: no confluence, alpha does not act.
    s1, d1 = _rhs(p, {}, 5.0, 0.0)
    _, d1b = _rhs(BASE.with_updates(tee_bore=0.05), {}, 5.0, 0.0)
    assert d1[K.P1] == d1b[K.P1]


def test_accumulator_adds_its_gas_compliance():
    p = BASE.with_updates(pump_flow=1e-4, accumulator_volume=1e-3, accumulator_precharge=3e6)
    s, ds = _rhs(p, {K.PSUP: 5e6}, 10.0, 10.0)
    _, ds_oil = _rhs(p.with_updates(accumulator_volume=0.0), {K.PSUP: 5e6}, 10.0, 10.0)
    flow = ds_oil[K.PSUP] * p.supply_volume / p.bulk_modulus  # Q_p - sum S, from the oil-only supply
    pabs, p0abs = 5e6 + 1e5, 3e6 + 1e5
    comp = p.supply_volume / p.bulk_modulus + 1e-3 * (p0abs / pabs) ** (1 / 1.4) / (1.4 * pabs)
    assert ds[K.PSUP] == pytest.approx(flow / comp, rel=1e-9)
    assert abs(ds[K.PSUP]) < abs(ds_oil[K.PSUP]) / 10  # a gas accumulator has far more compliance
    with pytest.raises(ConfigError, match="precharge"):
        make_params({"accumulator_volume": 1e-3, "accumulator_precharge": 7e6})


def test_new_parameters_at_their_null_values_are_the_baseline_bit_for_bit():
    nulls = BASE.with_updates(confluence_coefficient=1.0, drain_junction_loss=0.0, accumulator_volume=0.0)
    specs = [run_spec(BASE, 20, 60, m) for m in ("single", "dual", "ideal")]
    same = [run_spec(nulls, 20, 60, m) for m in ("single", "dual", "ideal")]
    for a, b in zip(simulate_batch(specs), simulate_batch(same)):
        assert np.array_equal(a.coeffs, b.coeffs)
    changed = simulate_batch([run_spec(BASE.with_updates(drain_junction_loss=1.0), 20, 60, "single")])[0]
    assert changed.amplitude(1) < simulate_batch(specs[:1])[0].amplitude(1) * 0.99


@pytest.mark.parametrize("base", [BASE, BASE.with_updates(tee_bore=2.707e-3, confluence_coefficient=0.7807)],
                         ids=["defaults", "paper-variant"])
def test_diagnosis_catalogue_searches_only_models_the_margin_admits(base):
    from rig.diagnose.causes import catalogue

    for cause in catalogue(base):
        for q in cause.params:
            for value in (q.low, q.high):
                base.with_updates(**{q.field: value})  # every end of every range is accepted
    g2 = next(c for c in catalogue(base) if c.name == "valve_mismatch").primary
    # valve 2's spread 0.85-1.15 is inside the search now (before: clipped at 1.02)
    assert g2.low <= 0.85 and g2.high >= 1.15
    assert base.with_updates(valve2_gain_ratio=g2.high).tee_epsilon <= TEE_EPS_MAX


def test_confluence_loss_vanishes_with_the_second_jet():
    # Valve 1 fully open into chamber 1 at 3 MPa; valve 2 opens from 0 to 10 V. The loss acts
    # through the split phi = 2 q_a q_b/(q_a^2 + q_b^2) of the lossless tee's branch flows, so the
    # merged flow starts at valve 1's own and rises; before, alpha switched on at any opening
    # (16.61 -> 12.97 L/min at 1e-6 of valve 1's opening).
    from rig.model.paper import paper_variant_params

    p = paper_variant_params(BASE)

    def q1(u2):
        s, ds = _rhs(p, {K.P1: 3e6}, 10.0, u2)
        return _chamber_flow(p, s, ds, 1)

    alone = q1(0.0)
    assert alone * 6e4 == pytest.approx(16.61, abs=0.01)
    assert q1(1e-5) == pytest.approx(alone, rel=1e-6)  # no drop at 1e-6
    u2 = np.concatenate([[0.0, 1e-5, 1e-3], np.linspace(0.01, 10.0, 400)])
    q = np.array([q1(u) for u in u2])
    assert np.all(np.diff(q) >= 0.0)  # monotone
    assert np.max(np.abs(np.diff(q))) < 0.01 * alone  # continuous on a 25 mV grid: no step
    # Equal split: the former form alpha*C_i in the closed form of spec §3, exactly.
    c = p.discharge_coefficient * p.area_gradient * p.valve_gain * 10 * math.sqrt(2 / p.density)
    kb = p.density / (2 * p.tee_area**2)
    ac = p.confluence_coefficient * c
    g = 2 * ac / math.sqrt(1 - kb * ac * ac)
    dp = p.supply_pressure - 3e6
    r = dp / (dp * dp + p.orifice_transition**2) ** 0.25
    assert q[-1] == pytest.approx(g * r / math.sqrt(1 + kb * g * g), rel=1e-12)
    assert q[-1] * 6e4 == pytest.approx(20.28, abs=0.01)
