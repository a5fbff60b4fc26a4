"""Issue 24, "wrong units pass silently": every model parameter has a physical range, checked on
every way in (--set, --vary, a config file, POST /api/models, a model overlay); the error names the
parameter, its unit and the range, and guesses the value in the unit meant."""

from __future__ import annotations

import math

import pytest

from rig.cli import main
from rig.errors import ConfigError
from rig.model.overlay import load_overlay
from rig.model.params import DEFAULT_CONFIG, RigParams, load_params, make_params
from rig.store import Store
from rig.sweep.model_versions import ModelInvalid, ModelVersions

SUPPLY_6 = "supply_pressure is in Pa; 6 is outside 1e5–5e7; did you mean 6e6?"


def test_every_parameter_has_a_range_and_the_defaults_and_config_are_inside_it():
    from rig.model.params import Range, range_of

    for name, field in RigParams.model_fields.items():
        assert any(isinstance(m, Range) for m in field.metadata), f"{name} has no Range"
        r = range_of(name)
        assert r.contains(field.default), name
    for name, value in load_params(DEFAULT_CONFIG).model_dump().items():  # config/rig.toml, the golden defaults
        assert range_of(name).contains(value), name


def test_every_value_the_diagnosis_searches_is_inside_the_ranges():
    from rig.diagnose.causes import catalogue
    from rig.model.params import range_of

    for cause in catalogue(load_params(DEFAULT_CONFIG)):
        for q in cause.params:
            for v in (q.low, q.high, q.null):
                assert range_of(q.field).contains(v), (cause.name, q.field, v)


@pytest.mark.parametrize("values, message", [
    ({"supply_pressure": 6}, SUPPLY_6),
    ({"piston_diameter": 60}, "piston_diameter is in m; 60 is outside 0.005–1; did you mean 0.06?"),
    ({"dead_volume": 5}, "dead_volume is in m^3; 5 is outside 1e-8–0.01; did you mean 5e-6?"),
    ({"mass": 1e-300}, "mass is in kg; 1e-300 is outside 0.01–1e4"),
    ({"pump_flow": 1e-300}, "pump_flow is in m^3/s; 1e-300 is outside 1e-6–1 (or inf = off)"),
    ({"valve2_gain_ratio": 3}, "valve2_gain_ratio is a ratio (no unit); 3 is outside 0.2–1.5"),
    ({"mass": 10**400}, "mass = an integer of 401 digits is not a usable number; mass is in kg, within 0.01–1e4"),
])
def test_a_value_outside_its_range_is_refused_with_unit_and_range(values, message):
    with pytest.raises(ConfigError) as err:
        make_params(values, where="here")
    assert str(err.value) == f"here: {message}"
    assert len(str(err.value)) < 200  # never a 300-digit number


def test_off_values_and_the_range_ends_are_accepted():
    p = make_params({"pump_flow": math.inf, "coulomb_friction": 0.0, "mass": 0.01, "supply_pressure": 5e7})
    assert p.pump_flow == math.inf and p.mass == 0.01


def test_set_on_the_command_line(capsys):
    rc = main(["simulate", "--frequency", "20", "--command", "100", "--set", "supply_pressure=6"])
    err = capsys.readouterr().err
    assert rc == 2 and "--set 'supply_pressure=6'" in err and SUPPLY_6 in err and "Traceback" not in err


def test_set_by_symbol(capsys):
    rc = main(["simulate", "--frequency", "20", "--command", "100", "--set", "p_s=6"])
    assert rc == 2 and SUPPLY_6 in capsys.readouterr().err


@pytest.mark.parametrize("vary", ["supply_pressure=4:8:3", "supply_pressure=4,8"])
def test_vary_of_an_envelope_study(vary, tmp_path, capsys):
    rc = main(["study", "envelope", "--vary", vary, "--frequencies", "50", "--commands", "100",
               "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "supply_pressure is in Pa; 4 is outside 1e5–5e7; did you mean 4e6?" in err
    assert not (tmp_path / "o.csv").exists()


def test_vary_of_a_sensitivity_study(tmp_path, capsys):
    rc = main(["study", "sensitivity", "--vary", "supply_pressure=4:8", "--at", "50:100", "--samples", "8",
               "--out", str(tmp_path / "o.csv")])
    assert rc == 2 and "supply_pressure is in Pa; 4 is outside 1e5–5e7" in capsys.readouterr().err


def test_a_config_file(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace("supply_pressure = 6.0e6", "supply_pressure = 6"))
    with pytest.raises(ConfigError, match="supply_pressure is in Pa; 6 is outside 1e5–5e7; did you mean 6e6"):
        load_params(cfg)


def test_a_model_overlay(tmp_path, capsys):
    f = tmp_path / "m.toml"
    f.write_text("[model]\nsupply_pressure = 6\n")
    with pytest.raises(ConfigError) as err:
        load_overlay(load_params(DEFAULT_CONFIG), f)
    assert str(f) in str(err.value) and SUPPLY_6 in str(err.value)
    rc = main(["simulate", "--frequency", "20", "--command", "100", "--model", str(f)])
    assert rc == 2 and SUPPLY_6 in capsys.readouterr().err


def _versions(tmp_path) -> ModelVersions:
    return ModelVersions(Store(tmp_path / "rig.db"), load_params(DEFAULT_CONFIG), lambda: None, "test")


@pytest.mark.parametrize("values, message", [
    ({"supply_pressure": 6}, SUPPLY_6),
    ({"p_s": 6}, SUPPLY_6),
    ({"m": 10**400}, "mass = an integer of 401 digits is not a usable number"),
])
def test_post_api_models(values, message, tmp_path):
    """What POST /api/models runs (the 422 the API answers is ModelInvalid's text); nothing is stored."""
    versions = _versions(tmp_path)
    with pytest.raises(ModelInvalid) as err:
        versions.create_manual(values, "", "me")
    assert message in str(err.value)
    assert [v["id"] for v in versions.list()["versions"]] == [0]


def test_adopting_an_overlay_file_as_a_version(tmp_path):
    """``rig serve --model FILE``'s path, and a diagnosis' fitted values (the same check_overlay)."""
    with pytest.raises(ModelInvalid, match="supply_pressure is in Pa; 6 is outside"):
        _versions(tmp_path).adopt_overlay({"supply_pressure": 6.0}, "file m.toml", "me")
