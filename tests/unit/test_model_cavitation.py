"""Cavitation conserves oil (issue 30): a chamber at 0 Pa keeps a void volume that the
inflow must fill before the pressure rises again, and every result says when a run cavitated."""

import math

import numpy as np
import pytest

from rig.diagnose.executor import refuse_cavitated
from rig.errors import SimulationError
from rig.model import kernel as K
from rig.model import load_params, run_spec, simulate_batch
from rig.model.simulate import initial_state, simulate_counts

BASE = load_params()


def _oil_content(p, state):
    """Oil in chamber 1 as a volume at 0 Pa: (V1 - void) exp(p1/beta), which the continuous
    model dp/dt = beta/V (q - dV/dt) conserves exactly when no valve is open."""
    v1 = p.dead_volume + p.cap_area * (p.stroke / 2 + state[K.X])
    return (v1 - state[K.VOID1]) * math.exp(state[K.P1] / p.bulk_modulus)


@pytest.mark.parametrize("clip", [False, True])
def test_closed_chamber_keeps_its_oil_only_with_the_void(clip):
    # Valves closed, the piston thrown towards the cap end against a spring: chamber 1
    # expands, cavitates, and the spring pushes the piston back.
    p = BASE.with_updates(load_stiffness=1e6, viscous_damping=0.0, cavitation_clip=clip)
    s0 = initial_state(p)
    s0[K.V] = -2.0
    before = _oil_content(p, s0)
    zeros = np.zeros(60, dtype=np.int16)
    tr = simulate_counts(p, zeros, zeros, state0=s0, substeps=40)
    assert tr.cavitated_s > 0.0  # the test reaches cavitation
    after = _oil_content(p, tr.final_state)
    if clip:
        # the spec's clip makes 0.5 % of the chamber's oil, and the void "refills" in 1 ms
        assert abs(after / before - 1) > 3e-3 and tr.cavitated_s < 2e-3
    else:
        # conserved to the integrator's error (first order at the regime switch: 2.7e-7 at 160 substeps)
        assert after == pytest.approx(before, rel=5e-6)
        assert tr.final_state[K.VOID_MAX] > 1e-6 and tr.cavitated_s > 0.04  # the void takes 53 ms to fill


def test_no_cavitation_means_the_clip_and_the_void_agree_exactly():
    specs = [run_spec(BASE, 20, 100, m) for m in ("single", "dual")]
    clip = [run_spec(BASE.with_updates(cavitation_clip=True), 20, 100, m) for m in ("single", "dual")]
    for a, b in zip(simulate_batch(specs), simulate_batch(clip)):
        assert np.array_equal(a.coeffs, b.coeffs) and not a.cavitated


def test_every_result_says_when_a_run_cavitated_and_a_fit_refuses_it():
    stiff = BASE.with_updates(load_stiffness=3e6)
    h, ok = simulate_batch([run_spec(stiff, 5, 100, "dual"), run_spec(BASE, 5, 100, "dual")])
    assert h.cavitated and h.cavitated_s > 0.01 and h.max_void_m3 > 0
    assert not ok.cavitated and ok.cavitated_s == 0.0
    assert h.scaled(1.1).cavitated  # the measurement chain keeps the flag
    err = refuse_cavitated(h)
    assert isinstance(err, SimulationError) and "cavitated" in str(err)
    assert refuse_cavitated(ok) is ok


def test_the_diagnosis_door_refuses_clip_cavitation_and_keeps_the_void_models():
    from rig.diagnose.executor import run_batch

    void = BASE.with_updates(load_stiffness=3e6)
    clip = void.with_updates(cavitation_clip=True)
    a, b = run_batch([run_spec(clip, 5, 100, "dual"), run_spec(void, 5, 100, "dual")], substeps=10)
    assert isinstance(a, SimulationError) and "cavitated" in str(a)
    assert not isinstance(b, SimulationError) and b.cavitated
