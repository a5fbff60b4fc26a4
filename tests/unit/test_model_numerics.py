"""The substeps the model chooses (rig.model.numerics) give converged answers where the system is stiff.

Target: harmonic 1 within 0.01 % in amplitude and 0.01 deg in phase of a run with 4x the
substeps, for friction up to 1 kN and spool lags down to the smallest allowed value.
"""

import math

import numpy as np
import pytest

from rig.errors import ConfigError, SimulationError
from rig.model import load_params, run_spec, simulate_batch
from rig.model.numerics import DEFAULT_SUBSTEPS, substeps_for
from rig.model.params import MIN_SPOOL_LAG

BASE = load_params()
POINTS = [(10, 100), (50, 20), (50, 100)]
AMP_TOL = 1e-4  # 0.01 %
PHASE_TOL_DEG = 0.01


def _specs(p):
    return [run_spec(p, f, c, m) for f, c in POINTS for m in ("single", "dual")]


def _worst(p, n, fine):
    """Largest amplitude (relative) and phase (deg) difference of harmonic 1 between n and fine substeps."""
    specs = _specs(p)
    coarse = simulate_batch(specs, substeps=n)
    ref = simulate_batch(specs, substeps=fine)
    r = np.array([a.coeffs[0] / b.coeffs[0] for a, b in zip(coarse, ref)])
    return float(np.max(np.abs(np.abs(r) - 1))), float(np.max(np.abs(np.degrees(np.angle(r)))))


STIFF = [
    {"coulomb_friction": 300.0},
    {"coulomb_friction": 1000.0},
    {"valve_time_constant": MIN_SPOOL_LAG},
    {"valve_time_constant": 3e-5},
    {"valve2_lag": MIN_SPOOL_LAG},
    {"coulomb_friction": 1000.0, "valve_time_constant": MIN_SPOOL_LAG, "load_mass": 0.0},
    {"bulk_modulus": 3e9, "load_stiffness": 1e8, "mass": 1.0},
]


@pytest.mark.parametrize("changes", STIFF, ids=lambda c: ",".join(f"{k}={v:g}" for k, v in c.items()))
def test_chosen_substeps_are_converged(changes):
    p = BASE.with_updates(**changes)
    n = substeps_for(p)
    amp, phase = _worst(p, n, 4 * n)
    assert amp < AMP_TOL and phase < PHASE_TOL_DEG, (n, amp, phase)


def test_the_old_fixed_ten_substeps_were_not_converged_at_1_kN():
    """The sweep above can fail: 10 substeps at 1 kN are off by far more than the target."""
    p = BASE.with_updates(coulomb_friction=1000.0)
    amp, _ = _worst(p, DEFAULT_SUBSTEPS, 4 * substeps_for(p))
    assert amp > 10 * AMP_TOL and substeps_for(p) == 50


def test_the_baseline_keeps_ten_substeps_and_its_numbers():
    assert substeps_for(BASE) == DEFAULT_SUBSTEPS == 10
    specs = _specs(BASE)
    a, b = simulate_batch(specs), simulate_batch(specs, substeps=10)
    assert all(np.array_equal(x.coeffs, y.coeffs) for x, y in zip(a, b))


def test_a_mixed_batch_integrates_each_run_with_its_own_substeps():
    stiff = BASE.with_updates(coulomb_friction=1000.0)
    specs = [run_spec(BASE, 20, 100, "dual"), run_spec(stiff, 20, 100, "dual")]
    mixed = simulate_batch(specs)
    alone = [simulate_batch([specs[0]], substeps=10)[0], simulate_batch([specs[1]], substeps=50)[0]]
    assert all(np.array_equal(x.coeffs, y.coeffs) for x, y in zip(mixed, alone))


def test_substeps_grow_with_the_stiffness():
    assert substeps_for(BASE.with_updates(coulomb_friction=1000.0)) > substeps_for(BASE.with_updates(coulomb_friction=300.0))
    assert substeps_for(BASE.with_updates(valve_time_constant=1e-5)) == math.ceil(1e-3 / 1e-5)
    # a heavier load is less stiff for the same friction
    assert substeps_for(BASE.with_updates(coulomb_friction=1000.0, load_mass=90.0)) < 50


def test_too_stiff_or_too_fast_parameters_are_refused_clearly():
    with pytest.raises(SimulationError, match="too stiff.*friction"):
        substeps_for(BASE.with_updates(coulomb_friction=5000.0, mass=0.01))
    with pytest.raises(SimulationError, match="too stiff"):
        simulate_batch([run_spec(BASE.with_updates(coulomb_friction=5000.0, mass=0.01), 20, 100, "dual")])
    out = simulate_batch([run_spec(BASE.with_updates(coulomb_friction=5000.0, mass=0.01), 20, 100, "dual")],
                         raise_errors=False)
    assert isinstance(out[0], SimulationError)
    with pytest.raises(ConfigError, match="below the smallest spool lag"):
        BASE.with_updates(valve2_lag=MIN_SPOOL_LAG / 2)
