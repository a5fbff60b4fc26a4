"""The step rule (issue 30) includes the chamber rate through an open orifice at Delta p -> 0,
measured here from the kernel's own right-hand side, and holds 0.01 % at range corners."""

import numpy as np
import pytest

from rig.model import kernel as K
from rig.model import load_params
from rig.model.numerics import substeps_for
from rig.model.signatures import convergence
from rig.model.simulate import param_vector

BASE = load_params()
RK4_LIMIT = 2.78  # RK4's stability limit on the negative real axis


def _drain_rate(p):
    """-d(dp2/dt)/dp2 with both valves fully open (+10 V) and chamber 2 at the tank pressure:
    chamber 2 drains through both orifices at Delta p = 0, at mid-stroke."""
    pv = param_vector(p)
    rates = []
    for dp in (1.0, -1.0):
        s = np.zeros(K.N_STATE)
        s[K.P1], s[K.PSUP] = 3e6, p.supply_pressure
        s[K.P2] = p.tank_pressure + 50.0 + dp
        ds = np.zeros(K.N_STATE)
        K.rhs(s, 10.0, 10.0, pv, False, ds)
        rates.append(ds[K.P2])
    return -(rates[0] - rates[1]) / 2.0


@pytest.mark.parametrize("changes", [{}, {"bulk_modulus": 3e9}, {"bulk_modulus": 3e9, "load_stiffness": 2e7},
                                     {"valve2_gain_ratio": 1.02, "bulk_modulus": 2e9}, {"dead_volume": 1e-6}])
def test_every_step_is_inside_rk4s_stability_at_the_orifice_rate(changes):
    p = BASE.with_updates(**changes)
    lam = _drain_rate(p)
    assert lam > 1e4  # the mode exists: 2.3e4 1/s at the defaults
    h = p.plc_period / substeps_for(p)
    assert lam * h < RK4_LIMIT, (changes, lam, substeps_for(p))


def test_defaults_keep_ten_substeps():
    assert substeps_for(BASE) == 10


@pytest.mark.parametrize("changes", ["beta_e=3e9,Q_p=5e-5", "k_L=1e8"])
def test_corner_within_a_hundredth_of_a_percent(changes):
    from rig.model.signatures import _parse

    n, amp, ph = convergence(_parse(BASE, changes))
    assert amp < 1e-4 and ph < 0.01, (changes, n, amp, ph)
