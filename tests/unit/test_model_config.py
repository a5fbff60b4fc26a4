"""Config validation and command tables: bad input is rejected clearly."""

import numpy as np
import pytest

from rig.errors import ConfigError, SimulationError, TableError
from rig.model import command_table, load_params, make_params, simulate_table, volts_to_counts
from rig.model.params import DEFAULT_CONFIG, RigParams
from rig.model.table import nearest_workable_frequencies, periods_in_table


def test_default_config_holds_the_spec_table():
    p = load_params()
    assert p == RigParams()  # the file and the code agree on every default
    assert p.rod_area / p.cap_area == pytest.approx(0.660, abs=5e-4)
    assert p.rod_diameter / p.piston_diameter == pytest.approx(0.583, abs=5e-4)


def test_bad_value_names_key_value_and_range(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace("mass = 10.0", "mass = -3.0"))
    with pytest.raises(ConfigError) as err:
        load_params(cfg)
    msg = str(err.value)
    assert str(cfg) in msg and "mass is in kg; -3 is outside 0.01–1e4" in msg


def test_a_value_in_the_wrong_unit_in_the_config_names_unit_range_and_guess(tmp_path):
    """Issue 24: the config's supply_pressure = 6 (meant as MPa) is refused, not simulated."""
    cfg = tmp_path / "rig.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace("supply_pressure = 6.0e6", "supply_pressure = 6"))
    with pytest.raises(ConfigError) as err:
        load_params(cfg)
    assert str(err.value) == f"{cfg}: supply_pressure is in Pa; 6 is outside 1e5–5e7; did you mean 6e6?"


def test_unknown_key_and_broken_toml_are_named(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[model]\nmas = 10.0\n")
    with pytest.raises(ConfigError, match="mas is not a model parameter"):
        load_params(cfg)
    cfg.write_text("[model]\nmass = = 3\n")
    with pytest.raises(ConfigError, match="line 2"):
        load_params(cfg)
    with pytest.raises(ConfigError, match="does not exist"):
        load_params(tmp_path / "missing.toml")


def test_sink_flow_constraint_is_checked():
    with pytest.raises(ConfigError, match="tee bore area"):
        make_params({"tee_bore": 2.0e-3})
    with pytest.raises(ConfigError, match="valve 2"):
        make_params({"valve2_gain_ratio": 1.5})  # 1.5 * 0.69 A_p > A_p
    with pytest.raises(ConfigError, match="margin"):
        make_params({"valve2_gain_ratio": 1.4})  # 0.97 A_p fits the closed form (eps 0.93), not the tee's margin 0.75
    make_params({"valve2_gain_ratio": 1.25})  # eps = 0.745 <= 0.75


def test_other_physical_checks():
    with pytest.raises(ConfigError, match="rod_diameter"):
        make_params({"rod_diameter": 0.07})
    with pytest.raises(ConfigError, match="never open"):
        make_params({"spool_overlap": 4.9e-4, "valve_gain": 4e-5})
    with pytest.raises(ConfigError, match="unknown model parameter 'bogus'"):
        make_params({"bogus": 1})
    assert make_params({"tau": 1e-3}).valve_time_constant == 1e-3  # symbol aliases


@pytest.mark.parametrize("f,k,length", [(5, 1, 200), (20, 1, 50), (30, 3, 100), (35, 7, 200), (45, 9, 200)])
def test_whole_period_tables(f, k, length):
    t = command_table(f, 100)
    assert t.periods_in_table == k and t.counts.size == length
    assert t.counts.dtype == np.int16 and np.abs(t.counts).max() <= 27648


def test_table_follows_spec_rounding():
    t = command_table(20, 60)
    n = np.arange(50)
    expect = np.clip(np.round(27648 * 6.0 * np.sin(2 * np.pi * 20 * n * 1e-3) / 10), -27648, 27648)
    assert np.array_equal(t.counts, expect.astype(np.int16))
    assert command_table(5, 100).counts.max() == 27648  # n = 50 is the sine's crest
    assert t.run_samples(8) == 400 and command_table(15, 50).run_samples(8) == 533


def test_unworkable_frequency_names_nearest():
    assert periods_in_table(7.3) is None  # 1000/7.3 needs 73 periods = 10000 samples
    with pytest.raises(TableError) as err:
        command_table(7.3, 50)
    near = nearest_workable_frequencies(7.3)
    assert len(near) == 2 and near[0] < 7.3 < near[1]
    for f in near:
        assert periods_in_table(f) is not None
        assert f"{f:g} Hz" in str(err.value)


@pytest.mark.parametrize("f,c", [(0, 50), (-5, 50), (float("nan"), 50), (20, 120), (20, -1)])
def test_bad_points_are_rejected(f, c):
    with pytest.raises(TableError):
        command_table(f, c)


def test_volts_beyond_range_are_rejected_not_clipped():
    assert volts_to_counts([10.0, -10.0, 5.0]).tolist() == [27648, -27648, 13824]
    with pytest.raises(TableError, match="beyond the SM332 range"):
        volts_to_counts([10.5])


def test_end_stop_is_an_error_not_a_result():
    # A 5 Hz full command on a rig whose flow gain is 3x too high drifts into the end stop.
    p = make_params({"valve_gain": 2.9e-4, "area_gradient": 1.9e-3})
    with pytest.raises(SimulationError, match="end stop"):
        simulate_table(p, command_table(5, 100), "single", periods=40)


def test_config_lookup_order(tmp_path, monkeypatch):
    """--config, then $RIG_CONFIG, then ./config/rig.toml, then the checkout's file, else the built-in defaults."""
    from rig.model.params import find_config

    monkeypatch.delenv("RIG_CONFIG", raising=False)
    monkeypatch.chdir(tmp_path)
    assert find_config() == DEFAULT_CONFIG  # in a source checkout
    local = tmp_path / "config" / "rig.toml"
    local.parent.mkdir()
    local.write_text("[model]\nmass = 12.0\n")
    assert find_config() == local and load_params().mass == 12.0
    env = tmp_path / "other.toml"
    env.write_text("[model]\nmass = 14.0\n")
    monkeypatch.setenv("RIG_CONFIG", str(env))
    assert load_params().mass == 14.0
    assert load_params(local).mass == 12.0  # an explicit path wins
    monkeypatch.setenv("RIG_CONFIG", str(tmp_path / "missing.toml"))
    with pytest.raises(ConfigError, match=r"missing.toml \(named by \$RIG_CONFIG\) does not exist"):
        load_params()


def test_installed_package_without_a_config_file_uses_the_spec_defaults(tmp_path, monkeypatch):
    import rig.model.params as params

    monkeypatch.delenv("RIG_CONFIG", raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(params, "DEFAULT_CONFIG", tmp_path / "not-installed" / "rig.toml")
    assert params.find_config() is None
    assert params.load_params() == RigParams()
