"""The kernel's tee against the independent generator's (tests/independent/physics.py, which shares
no code with rig/): the chamber flows on a grid of chamber pressure and both spool openings, for
valves of one type that differ (g2 = 0.85 and 1.15, the spread the tee's margin admits), with and
without the paper variant's confluence loss."""

import itertools

import numpy as np
import pytest

from rig.model import kernel as K
from rig.model import load_params
from rig.model.params import TEE_EPS_MAX
from rig.model.simulate import param_vector
from tests.independent.physics import TEE_MARGIN, Batch, Physics, rhs

PRESSURES = (0.02e6, 1.0e6, 3.0e6, 5.5e6, 5.99e6)  # p_j, both chambers (each valve feeds one, drains the other)
VOLTS = (-10.0, -6.0, -1.0, -1e-4, 0.0, 1e-5, 0.3, 4.0, 10.0)
GRID = list(itertools.product(PRESSURES, VOLTS, VOLTS))


def _kernel_flows(p, ideal=False):
    """Net valve flow into each chamber [m^3/s] at x = 0, v = 0: q_j = dp_j/dt V_j / beta."""
    pv = param_vector(p)
    v1 = p.dead_volume + p.cap_area * p.stroke / 2
    v2 = p.dead_volume + p.rod_area * p.stroke / 2
    out = np.empty((len(GRID), 2))
    for i, (pj, u1, u2) in enumerate(GRID):
        s = np.zeros(K.N_STATE)
        s[K.P1], s[K.P2], s[K.PSUP] = pj, pj, p.supply_pressure
        ds = np.zeros(K.N_STATE)
        K.rhs(s, u1, u2, pv, ideal, ds)
        out[i] = ds[K.P1] * v1 / p.bulk_modulus, ds[K.P2] * v2 / p.bulk_modulus
    return out


def _independent_flows(ph, ideal=False):
    b = Batch(ph, np.full(len(GRID), ideal))
    y = np.zeros((7, len(GRID)))
    pj = np.array([g[0] for g in GRID])
    y[2], y[3], y[6] = pj, pj, ph.ps
    d = rhs(b, y, np.array([g[1] for g in GRID]), np.array([g[2] for g in GRID]))
    v1 = ph.V0 + b.A1 * ph.Ls / 2
    v2 = ph.V0 + b.A2 * ph.Ls / 2
    return np.stack([d[2] * v1 / ph.beta, d[3] * v2 / ph.beta], axis=1)


@pytest.mark.parametrize("g2", [0.85, 1.0, 1.15])
@pytest.mark.parametrize("variant", ["spec", "paper"])
def test_chamber_flows_match_the_independent_tee(g2, variant):
    base = load_params().with_updates(valve2_gain_ratio=g2)
    ph = Physics(g2=g2)
    if variant == "paper":
        base = base.with_updates(confluence_coefficient=0.7807, tee_bore=2.707e-3)
        ph = ph.with_(alpha=0.7807, dp=2.707e-3)
    ours, theirs = _kernel_flows(base), _independent_flows(ph)
    scale = np.abs(theirs).max()
    assert scale > 3e-4  # about 20 L/min: the grid reaches full flow
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-12 * scale)


def test_the_generator_keeps_the_same_margin():
    assert TEE_MARGIN == TEE_EPS_MAX
    Batch(Physics(g2=1.15), np.zeros(1, bool))
    Batch(Physics(dp=2.25e-3), np.zeros(1, bool))
    with pytest.raises(ValueError, match="margin"):
        Batch(Physics(g2=1.28), np.zeros(1, bool))


def test_confluence_loss_at_a_faint_second_jet_is_no_loss_in_either_model():
    # valve 2 at 1e-6 of valve 1: the merged flow is valve 1's alone (to 1e-6) in both models
    base = load_params().with_updates(confluence_coefficient=0.7807, tee_bore=2.707e-3)
    ph = Physics(alpha=0.7807, dp=2.707e-3)
    ours, theirs = _kernel_flows(base), _independent_flows(ph)
    for i, (pj, u1, u2) in enumerate(GRID):
        if u1 == 10.0 and u2 == 1e-5:
            alone = GRID.index((pj, 10.0, 0.0))
            assert ours[i, 0] == pytest.approx(ours[alone, 0], rel=2e-6)
            assert theirs[i, 0] == pytest.approx(theirs[alone, 0], rel=2e-6)
