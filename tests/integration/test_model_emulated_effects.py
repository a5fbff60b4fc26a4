"""Each new catalogue effect, hidden in the emulated rig, changes what the S7 + VIBXPERT chain
measures in the direction its physics says (docs/model.md). Noise off, time scale 0."""

import math

import numpy as np
import pytest

from rig.model import command_table
from rig.sim.cli import parse_effect
from rig.sim.testing import rig_session
from rig.vibxpert.parser import parse_export

RUNS = [(10, 100, "single"), (10, 100, "dual"), (50, 100, "dual")]


def _measure(folder, effects):
    """Harmonic 1 of every run in RUNS as the emulated VIBXPERT recorded it."""
    out = {}
    with rig_session(folder, effects=effects, noise=False) as (emu, cli):
        for f, c, valves in RUNS:
            table = command_table(f, c)
            n = table.run_samples(8)
            cli.upload_tables(table.counts)
            rid = cli.start_run(valves, n)
            cli.wait_done(30, rid)
            rec = parse_export(emu.wait_for_export(rid, 30))
            out[(f, c, valves)] = rec.harmonics(f, n * emu.params.plc_period, 8).coeffs[0]
    return out


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    return _measure(tmp_path_factory.mktemp("baseline"), {})


def _ratios(tmp_path, baseline, text):
    name, value = parse_effect(text)  # the symbols of `rig emulator --effect`
    got = _measure(tmp_path, {name: value})
    return {k: got[k] / baseline[k] for k in baseline}


def _lag_deg(r):
    return -math.degrees(np.angle(r))


def test_measurement_delay_is_a_phase_lag_of_360_f_tau(tmp_path, baseline):
    r = _ratios(tmp_path, baseline, "tau_m=0.0015")
    for (f, _c, m), v in r.items():
        assert abs(v) == pytest.approx(1.0, abs=2e-4), (f, m)
        assert _lag_deg(v) == pytest.approx(360 * f * 1.5e-3, abs=0.05), (f, m)


def test_specimen_spring_lowers_amplitude_and_leads_most_at_low_frequency(tmp_path, baseline):
    r = _ratios(tmp_path, baseline, "k_L=1e6")
    for k, v in r.items():
        assert abs(v) < 0.99, k  # the spring also holds back the open-loop drift: a static load
    lead10, lead50 = -_lag_deg(r[(10, 100, "dual")]), -_lag_deg(r[(50, 100, "dual")])
    assert lead10 > lead50 > 0


def test_added_mass_adds_lag_at_high_frequency(tmp_path, baseline):
    r = _ratios(tmp_path, baseline, "m_L=50")
    assert _lag_deg(r[(50, 100, "dual")]) > 0.5
    assert _lag_deg(r[(50, 100, "dual")]) > _lag_deg(r[(10, 100, "dual")])


def test_tank_back_pressure_lowers_amplitude_in_both_modes(tmp_path, baseline):
    r = _ratios(tmp_path, baseline, "p_T=5e5")
    for k, v in r.items():
        assert abs(v) < 0.99, k


def test_valve2_lag_leaves_single_runs_alone_and_lags_dual_runs(tmp_path, baseline):
    r = _ratios(tmp_path, baseline, "tau_2=0.002")
    assert r[(10, 100, "single")] == pytest.approx(1.0, abs=1e-12)
    assert 0 < _lag_deg(r[(10, 100, "dual")]) < _lag_deg(r[(50, 100, "dual")])


def test_supply_pressure_as_a_cause_raises_amplitude_about_as_its_square_root(tmp_path, baseline):
    r = _ratios(tmp_path, baseline, "p_s=6.3e6")
    for k, v in r.items():
        assert abs(v) - 1 == pytest.approx(math.sqrt(1.05) - 1, rel=0.3), k
