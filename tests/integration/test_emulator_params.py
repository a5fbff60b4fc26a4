"""The emulated rig is the configured rig: `rig demo --config` and `rig emulator --config` hand
the config's [model] parameters to the emulator, with the hidden effects on top of them."""

from __future__ import annotations

import pytest

from rig.cli import main
from rig.errors import ConfigError
from rig.model.params import load_params
from rig.sim import emulator as emulator_module


class _Stop(ConfigError):  # a clean exit 2 of the CLI, before anything starts
    pass


@pytest.fixture
def captured(monkeypatch):
    seen: dict = {}
    original = emulator_module.EmulatedPlc.__init__

    def spy(self, *a, **kw):
        original(self, *a, **kw)
        seen["params"] = self.params
        raise _Stop("stopped by the test")  # nothing is started: the parameters are what this test is about

    monkeypatch.setattr(emulator_module.EmulatedPlc, "__init__", spy)
    return seen


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("[model]\nsupply_pressure = 5.5e6\nmass = 12.0\n")
    return path


@pytest.mark.parametrize("command", [["emulator", "--port", "1102"], ["demo", "--fast", "--plc-port", "0"]])
def test_the_emulated_rig_follows_the_config_and_the_effects(tmp_path, captured, config, command):
    argv = [*command, "--config", str(config), "--effect", "tank_pressure=2e5"]
    if command[0] == "demo":
        argv += ["--data", str(tmp_path / "data")]
    assert main(argv) == 2
    p, defaults = captured["params"], load_params(None)
    assert (p.supply_pressure, p.mass, p.tank_pressure) == (5.5e6, 12.0, 2e5)
    assert defaults.supply_pressure != 5.5e6 and defaults.mass != 12.0  # the file, not the defaults, was used


def test_without_effects_the_emulator_takes_the_parameters_as_given(captured):
    params = load_params(None).with_updates(mass=11.0)
    with pytest.raises(_Stop):
        emulator_module.EmulatedPlc(params=params)
    assert captured["params"] == params
