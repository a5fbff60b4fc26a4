"""The wider catalogue (docs/model.md): bit-for-bit baseline at each null value, the
expected physics at a typical value, and the supply_droop null that §6 lacks."""

import math

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.model import RigStepper, analysis_window, fit_harmonics, command_table, expand_table, load_params, run_spec, simulate_batch, simulate_table

BASE = load_params()

# field -> (null value, typical value)
NEW_FIELDS = {
    "measurement_delay": (0.0, 1.5e-3),
    "load_stiffness": (0.0, 1e6),
    "load_mass": (0.0, 50.0),
    "tank_pressure": (0.0, 5e5),
    "valve2_lag": (0.0, 2e-3),
}


def _arrays(traj):
    return (traj.x, traj.v, traj.p1, traj.p2, traj.a)


@pytest.mark.parametrize("field", sorted(NEW_FIELDS))
@pytest.mark.parametrize("mode", ["single", "dual"])
def test_null_value_is_bit_for_bit_baseline(field, mode):
    null, typical = NEW_FIELDS[field]
    table = command_table(20, 100)
    base = simulate_table(BASE, table, mode)
    at_null = simulate_table(BASE.with_updates(**{field: null}), table, mode)
    for a, b in zip(_arrays(base), _arrays(at_null)):
        assert np.array_equal(a, b)
    moved = simulate_table(BASE.with_updates(**{field: typical}), table, mode)
    if field == "measurement_delay":  # the measurement chain, never the physics
        assert np.array_equal(moved.x, base.x) and moved.measurement_delay == typical
    elif field == "valve2_lag" and mode == "single":  # valve 2 is at 0 V in a single run
        assert np.array_equal(moved.x, base.x)
    else:
        assert not np.array_equal(moved.x, base.x)


def test_null_valve2_lag_keeps_a_common_spool_lag_bit_for_bit():
    table = command_table(20, 100)
    lagged = BASE.with_updates(valve_time_constant=1e-3)
    a = simulate_table(lagged, table, "dual")
    b = simulate_table(lagged.with_updates(valve2_lag=0.0), table, "dual")
    assert np.array_equal(a.x, b.x) and np.array_equal(a.p1, b.p1)


def test_a_pump_larger_than_the_demand_is_the_baseline():
    """§6's relief law lifted p_S (+1.7 % at 2e-3 m^3/s); the ideal relief holds p_S = p_s."""
    table = command_table(20, 100)
    base = simulate_table(BASE, table, "dual")
    for q_p in (2e-3, 1.0):
        big = simulate_table(BASE.with_updates(pump_flow=q_p), table, "dual")
        assert np.array_equal(big.x, base.x), q_p
    # ...and a pump smaller than the demand still sags the supply (the cause is not lost).
    small = simulate_table(BASE.with_updates(pump_flow=2.5e-4), table, "dual")
    assert np.max(np.abs(small.x)) < 0.98 * np.max(np.abs(base.x))


def test_supply_droop_converges_continuously_to_the_baseline():
    pts = [(5, 100), (50, 100)]
    base = _h1(BASE, pts, ("dual",))
    errs = []
    # The dual run at 100 % draws up to about 4.5e-4 m^3/s: the deficit shrinks to 0 as the
    # pump approaches it and stays exactly 0 above it (no jump at Q_p = inf).
    for q_p in (3e-4, 3.5e-4, 4e-4, 5e-4, 1e-3):
        ext = _h1(BASE.with_updates(pump_flow=q_p), pts, ("dual",))
        errs.append(max(abs(ext[k] / base[k] - 1) for k in base))
    assert errs[0] > errs[1] > errs[2] > 0.003
    assert errs[3] < 1e-12 and errs[4] < 1e-12


def _h1(params, points, modes=("single", "dual")):
    keys = [(f, c, m) for f, c in points for m in modes]
    hs = simulate_batch([run_spec(params, f, c, m) for f, c, m in keys])
    return {k: h.coeffs[0] for k, h in zip(keys, hs)}


GRID = [(f, c) for f in (5, 50) for c in (20, 100)]


def _ratio(field, value, points=GRID):
    ext = _h1(BASE.with_updates(**{field: value}), points)
    base = _h1(BASE, points)
    return {k: ext[k] / base[k] for k in base}


def test_measurement_delay_is_a_pure_phase_lag_linear_in_frequency():
    tau = 1.5e-3
    for (f, _c, _m), r in _ratio("measurement_delay", tau).items():
        assert abs(r) == pytest.approx(1.0, abs=1e-12)
        assert math.degrees(np.angle(r)) == pytest.approx(-360.0 * f * tau, abs=1e-9)


def test_measurement_delay_shifts_the_emulated_accelerometer():
    """RigStepper's record is the true acceleration tau_m later; zero before the trigger's tau_m."""
    f, tau, rate = 20.0, 1.5e-3, 25600.0
    table = command_table(f, 100)
    u = expand_table(table.counts, table.run_samples(8))
    records = {}
    for delay in (0.0, tau):
        st = RigStepper(BASE.with_updates(measurement_delay=delay))
        st.advance(u, u)
        records[delay] = st.acceleration_record(rate, u.size * BASE.plc_period)
    (t, a0), (_, a1) = records[0.0], records[tau]
    assert np.all(a1[t < tau] == 0.0) and np.any(a0[t < tau] != 0.0)
    window = analysis_window(f, u.size * BASE.plc_period)
    h0, h1 = (fit_harmonics(t, a, f, window, "acceleration", sample_rate_hz=rate) for a in (a0, a1))
    # Exact for the periodic part; the shifted settling transient leaves 1.4e-5 of
    # harmonic 1 in the window (the delay is 3 % of a period here): within 0.01 %.
    for k in (1, 2, 3):
        expected = np.exp(-1j * k * 2 * np.pi * f * tau)
        assert abs(h1.coeffs[k - 1] - expected * h0.coeffs[k - 1]) < 1e-4 * abs(h0.coeffs[0]), k


def test_a_specimen_spring_lowers_amplitude_most_where_the_stroke_is_largest():
    r = _ratio("load_stiffness", 1e6)
    for m in ("single", "dual"):
        low_f, high_f = abs(r[(5, 100, m)]) - 1, abs(r[(50, 100, m)]) - 1
        assert low_f < high_f < 0, m


def test_an_added_mass_adds_lag_growing_with_frequency():
    r = _ratio("load_mass", 50.0)
    for m in ("single", "dual"):
        lag5, lag50 = -np.angle(r[(5, 100, m)], deg=True), -np.angle(r[(50, 100, m)], deg=True)
        assert lag50 > lag5 and lag50 > 0.5, m


def test_tank_back_pressure_lowers_amplitude_in_both_modes():
    r = _ratio("tank_pressure", 5e5)
    for (f, c, m), v in r.items():
        assert abs(v) - 1 < -0.01, (f, c, m)


def test_valve2_lag_acts_on_dual_runs_only_with_lag_growing_with_frequency():
    r = _ratio("valve2_lag", 2e-3)
    for f, c in GRID:
        assert r[(f, c, "single")] == pytest.approx(1.0, abs=1e-12)
    lag5, lag50 = (-np.angle(r[(f, 100, "dual")], deg=True) for f in (5, 50))
    assert 0 < lag5 < lag50 and lag50 > 2.0


def test_supply_pressure_is_a_continuous_parameter():
    """Not new physics: the diagnosis fits p_s, so small changes must move the output smoothly."""
    pts = [(20, 100)]
    base = _h1(BASE, pts)
    d = {}
    for dp in (-0.02, -0.01, 0.01, 0.02):
        ext = _h1(BASE.with_updates(supply_pressure=BASE.supply_pressure * (1 + dp)), pts)
        d[dp] = abs(ext[(20, 100, "single")] / base[(20, 100, "single")]) - 1
    # about sqrt(p_s): +-1 % supply gives about +-0.5 % amplitude, monotone and nearly linear
    assert d[-0.02] < d[-0.01] < 0 < d[0.01] < d[0.02]
    assert d[0.01] == pytest.approx(0.005, rel=0.3)
    assert d[0.02] == pytest.approx(2 * d[0.01], rel=0.05)


def test_new_fields_are_validated_with_a_clear_message():
    with pytest.raises(ConfigError, match="tank_pressure"):
        BASE.with_updates(tank_pressure=BASE.supply_pressure)
    with pytest.raises(ConfigError, match="valve_time_constant = 1e-06 s is below"):
        BASE.with_updates(valve_time_constant=1e-6)
    with pytest.raises(ConfigError, match="measurement_delay"):
        BASE.with_updates(measurement_delay=-1e-3)
    with pytest.raises(ConfigError, match="load_mass"):
        BASE.with_updates(load_mass=1e4)


def test_symbols_name_the_new_fields():
    from rig.model.params import canonical_name

    assert [canonical_name(s) for s in ("tau_m", "k_L", "m_L", "p_T", "tau_2")] == [
        "measurement_delay", "load_stiffness", "load_mass", "tank_pressure", "valve2_lag"]
