"""Each §6 extension: bit-for-bit baseline at its null value, the expected direction at a typical one."""

import math

import numpy as np
import pytest

from rig.model import command_table, load_params, run_spec, simulate_batch, simulate_table

BASE = load_params()

# name -> (config key, null value, typical value)
EXTENSIONS = {
    "valve_dynamics": ("valve_time_constant", 0.0, 2e-3),
    "valve_mismatch": ("valve2_gain_ratio", 1.0, 0.8),
    "overlap": ("spool_overlap", 0.0, 5e-5),
    "leakage": ("leakage_coefficient", 0.0, 3e-12),
    "friction": ("coulomb_friction", 0.0, 150.0),
    "supply_droop": ("pump_flow", math.inf, 2.5e-4),
    "junction_loss": ("junction_loss", 0.0, 0.5),
    "bulk_modulus": ("bulk_modulus", 7.0e8, 3.0e8),
    "sensor_gain": ("sensor_gain", 1.0, 1.05),
}


@pytest.mark.parametrize("cause", sorted(EXTENSIONS))
def test_null_value_is_bit_for_bit_baseline(cause):
    key, null, typical = EXTENSIONS[cause]
    table = command_table(20, 100)
    base = simulate_table(BASE, table, "dual")
    at_null = simulate_table(BASE.with_updates(**{key: null}), table, "dual")
    for a, b in ((base.x, at_null.x), (base.v, at_null.v), (base.p1, at_null.p1), (base.p2, at_null.p2)):
        assert np.array_equal(a, b)
    # ...and the comparison can fail: the typical value changes something.
    moved = simulate_table(BASE.with_updates(**{key: typical}), table, "dual")
    if cause == "sensor_gain":  # physics unchanged, only what the sensor reports
        assert np.array_equal(moved.x, base.x) and moved.sensor_gain == typical
    else:
        assert not np.array_equal(moved.x, base.x)


def _h1(params, points, modes=("single", "dual")):
    specs = [run_spec(params, f, c, m) for f, c in points for m in modes]
    hs = simulate_batch(specs)
    return {(f, c, m): h.coeffs[0] for (f, c, m), h in zip([(f, c, m) for f, c in points for m in modes], hs)}


def _ratio(cause_value, points, key):
    """Complex ratio of harmonic 1 with the extension over the baseline, per run."""
    ext = _h1(BASE.with_updates(**{key: cause_value}), points)
    base = _h1(BASE, points)
    return {k: ext[k] / base[k] for k in base}


GRID = [(f, c) for f in (5, 50) for c in (20, 100)]


def _amp(r):
    return abs(r) - 1.0


def _phase(r):
    return math.degrees(np.angle(r))


def test_valve_dynamics_adds_phase_lag_growing_with_frequency():
    r = _ratio(2e-3, GRID, "valve_time_constant")
    for m in ("single", "dual"):
        lag5, lag50 = -_phase(r[(5, 100, m)]), -_phase(r[(50, 100, m)])
        assert 0 < lag5 < lag50, m
        assert lag50 > 5.0  # a 2 ms spool lag is tens of degrees at 50 Hz


def test_valve_mismatch_lowers_dual_only():
    r = _ratio(0.8, GRID, "valve2_gain_ratio")
    for f, c in GRID:
        assert r[(f, c, "single")] == pytest.approx(1.0, abs=1e-12)  # valve 2 is at 0 V in single runs
        assert _amp(r[(f, c, "dual")]) < -0.03


def test_overlap_deficit_is_largest_at_small_command():
    r = _ratio(5e-5, GRID, "spool_overlap")
    for f in (5, 50):
        for m in ("single", "dual"):
            small, large = _amp(r[(f, 20, m)]), _amp(r[(f, 100, m)])
            assert small < large < 0, (f, m)


def test_leakage_lowers_amplitude_most_at_small_command():
    r = _ratio(3e-12, GRID, "leakage_coefficient")
    for m in ("single", "dual"):
        assert _amp(r[(5, 20, m)]) < _amp(r[(5, 100, m)]) < 0, m


def test_friction_lowers_amplitude_most_at_small_command():
    r = _ratio(150.0, GRID, "coulomb_friction")
    for f in (5, 50):
        for m in ("single", "dual"):
            assert _amp(r[(f, 20, m)]) < _amp(r[(f, 100, m)]) < 0, (f, m)


def test_supply_droop_is_a_dual_deficit_growing_with_command():
    r = _ratio(2.5e-4, GRID, "pump_flow")
    for f in (5, 50):
        dual_small, dual_large = _amp(r[(f, 20, "dual")]), _amp(r[(f, 100, "dual")])
        # At 20 % the pump out-delivers the valves and the relief valve holds p_S
        # at p_s (docs/model.md: an ideal relief, not §6's 1e-8 law), so the
        # small-command run is the baseline; at full command the supply sags.
        assert dual_large < -0.02 and abs(dual_small) < 1e-12
        assert dual_large < _amp(r[(f, 100, "single")])  # the dual run draws more than the pump gives


def test_junction_loss_is_a_dual_deficit_growing_with_command():
    r = _ratio(0.5, GRID, "junction_loss")
    for f in (5, 50):
        assert _amp(r[(f, 100, "dual")]) < _amp(r[(f, 20, "dual")]) < 0
        # It also acts on one feeding valve, but less than on two merging streams.
        assert _amp(r[(f, 100, "dual")]) < _amp(r[(f, 100, "single")]) <= 0


def test_softer_oil_adds_lag_at_high_frequency():
    r = _ratio(3.0e8, GRID, "bulk_modulus")
    for m in ("single", "dual"):
        assert -_phase(r[(50, 100, m)]) > -_phase(r[(5, 100, m)])
        assert -_phase(r[(50, 100, m)]) > 0.5


def test_sensor_gain_scales_the_reported_signal_exactly():
    r = _ratio(1.05, GRID, "sensor_gain")
    for v in r.values():
        assert v == pytest.approx(1.05, rel=1e-12)


def test_extensions_compose():
    """Two extensions at once differ from each alone (they are options, not exclusive modes)."""
    pts = [(20, 100)]
    both = _h1(BASE.with_updates(valve_time_constant=2e-3, junction_loss=0.5), pts)
    tau = _h1(BASE.with_updates(valve_time_constant=2e-3), pts)
    zeta = _h1(BASE.with_updates(junction_loss=0.5), pts)
    k = (20, 100, "dual")
    assert both[k] != tau[k] and both[k] != zeta[k]
    assert abs(both[k]) < abs(tau[k])  # the tee loss still lowers the dual run
