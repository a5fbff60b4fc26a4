"""The measured noise on sweeps of the independent generator (tests/independent), with its chain's
creep of the mean position and mains hum (issue 27, classes 1-2): reading and noise only, no fit.

Before issue 27 every displacement record read 11-13 % amplitude noise from the creep alone."""

from __future__ import annotations

import numpy as np
import pytest

from rig.diagnose.load import load_sweep
from rig.diagnose.residuals import measured_runs
from rig.model import load_params
from tests.independent.cases import SMALL_GRID
from tests.independent.sweep import grid, make_sweep


@pytest.fixture(scope="module")
def params():
    return load_params()


def _runs(tmp_path, params, **kw):
    make_sweep(tmp_path / "s", grid=grid(**SMALL_GRID), seed=5, **kw)
    return measured_runs(load_sweep(tmp_path / "s"), params)


def test_creep_and_settling_of_a_displacement_record_are_not_noise(tmp_path, params):
    runs = _runs(tmp_path, params, causes=["friction"], quantity="displacement",
                 chain={"creep": {"rate": 5e-5, "settle": 2e-5, "tau": 0.1}})
    amp = np.array([r.noise[0] for r in runs])
    ph = np.array([r.noise[1] for r in runs])
    assert np.median(amp) < 2e-3, np.median(amp)  # 0.2 % (was 11-13 %)
    assert np.degrees(np.median(ph)) < 0.1
    assert np.max(amp) < 1e-2


def test_hum_on_the_fundamental_becomes_noise_of_the_50_hz_runs(tmp_path, params):
    """Mains pickup of a fixed size (0.5 m/s^2 at 50 Hz, 0.15 at 150 Hz) in acceleration records."""
    runs = _runs(tmp_path, params, causes=["valve_mismatch"], quantity="acceleration",
                 chain={"hum": {"amplitude": 0.5, "frequency": 50.0, "harmonics": (1.0, 0.0, 0.3)}})  # 0.5 m/s^2
    at50 = [r for r in runs if r.frequency_hz == 50.0]
    others = [r for r in runs if r.frequency_hz in (20.0, 35.0)]
    assert all(any("50 Hz mains line" in n for n in r.notes) for r in at50)
    assert not any(r.notes for r in others)
    # the hum is measured where it lies apart (20 and 35 Hz) and lands on the 50 Hz runs' harmonic 1
    assert min(r.noise[0] for r in at50) > 3 * float(np.median([r.noise[0] for r in others]))
    assert float(np.median([r.noise[0] for r in others])) < 2e-3
