"""Every simulated result carries its tee's credibility (rig.model.tee, docs/model.md "The tee's
margin"): the largest tee ratio eps the run's spools actually reached and the main pipe's largest
velocity head as a fraction of p_s - p_j, flagged past TEE_EPS_CREDIBLE / TEE_HEAD_CREDIBLE."""

import json
import math

import numpy as np
import pytest

from rig.cli import main
from rig.model import kernel as K
from rig.model import load_params, run_spec, simulate_batch, simulate_points
from rig.model.params import TEE_EPS_CREDIBLE, TEE_HEAD_CREDIBLE
from rig.model.simulate import initial_state, param_vector, simulate_table
from rig.model.table import command_table, expand_table
from tests.independent.physics import Batch, Physics, rhs

BASE = load_params()


def _eps_of(p, counts_max, g=1.0):
    x = p.valve_gain * counts_max * 10 / 27648 * g
    return (p.discharge_coefficient * p.area_gradient * x / p.tee_area) ** 2


def test_eps_is_the_largest_opening_the_run_reached_and_head_follows_the_closed_form():
    p = BASE.with_updates(valve2_gain_ratio=1.15)
    single, dual, ideal = simulate_batch([run_spec(p, 20, 60, m) for m in ("single", "dual", "ideal")])
    top = int(np.abs(command_table(20, 60).counts).max())
    assert single.tee_eps == pytest.approx(_eps_of(p, top), rel=1e-12)
    assert single.tee_head == pytest.approx(single.tee_eps, rel=1e-12)  # one valve alone: head = eps
    assert dual.tee_eps == pytest.approx(_eps_of(p, top, 1.15), rel=1e-12)  # valve 2, the larger
    assert ideal.tee_eps == 0.0 and ideal.tee_head == 0.0  # no tee in ideal superposition
    e = _eps_of(BASE, top)
    equal = simulate_batch([run_spec(BASE, 20, 60, "dual")])[0]
    assert equal.tee_head == pytest.approx(4 * e / (1 + 3 * e), rel=1e-12)  # two equal valves


@pytest.mark.parametrize("variant", [{}, {"confluence_coefficient": 0.7807, "tee_bore": 2.707e-3}])
def test_head_is_the_independent_tees_velocity_head(variant):
    # At the worst sample of a dual run with g2 = 1.15, the generator's own merged flow S_1 at a
    # large drop gives k_b S_1^2 / (p_s - p_1) = the reported head (times the regularisation's
    # Delta p / sqrt(Delta p^2 + p_tr^2) = 1 - 2e-6).
    p = BASE.with_updates(valve2_gain_ratio=1.15, **variant)
    h = simulate_batch([run_spec(p, 20, 100, "dual")])[0]
    top = int(command_table(20, 100).counts.max())
    ph = Physics(g2=1.15, alpha=p.confluence_coefficient, dp=p.tee_bore)
    b = Batch(ph, np.zeros(1, bool))
    y = np.zeros((7, 1))
    y[2], y[3], y[6] = 1e6, 1e6, ph.ps
    u = np.array([top * 10 / 27648])
    d = rhs(b, y, u, u)
    s1 = d[2, 0] * (ph.V0 + b.A1 * ph.Ls / 2) / ph.beta
    dp = ph.ps - 1e6
    head = b.kb * s1 * s1 / dp
    assert head == pytest.approx(h.tee_head * dp / math.sqrt(dp * dp + ph.ptr**2), rel=1e-9)
    assert h.tee_head > TEE_HEAD_CREDIBLE and not h.tee.credible


def test_with_a_spool_lag_eps_is_the_spools_own_largest_opening():
    # The spool lags the command; its largest opening, read off the kernel's own spool state
    # after every sample, is what eps is made of (not the command's).
    p = BASE.with_updates(valve_time_constant=2e-3)
    table = command_table(50, 100)
    counts = expand_table(table.counts, table.run_samples(8)).astype(np.int16)
    state = initial_state(p)
    pv = param_vector(p)
    rec = np.empty((11, 1))
    largest = 0.0
    for c in counts:
        K.integrate(state, np.array([c], np.int16), np.zeros(1, np.int16), pv, False, 10, rec)
        largest = max(largest, abs(state[K.XV1]))
    kernel_eps = (p.discharge_coefficient * p.area_gradient * largest / p.tee_area) ** 2
    traj = simulate_table(p, table, "single")
    assert traj.tee.eps == pytest.approx(kernel_eps, rel=1e-6)
    assert traj.tee.eps < 0.8 * _eps_of(p, int(counts.max()))  # the lag keeps the spool well short


def test_point_flags_and_a_credible_small_command():
    small, full = simulate_points(BASE, [(20, 40), (20, 100)])
    assert small.tee.credible and small.tee.flags == []  # 40 %: eps 0.076, head 0.25
    assert full.tee.eps > TEE_EPS_CREDIBLE and len(full.tee.flags) == 2


@pytest.mark.parametrize("g2", ["1.12", "0.88"])
def test_rig_simulate_runs_valve_spread_and_prints_its_credibility(g2, capsys):
    assert main(["simulate", "--frequency", "20", "--command", "100", "--set", f"valve2_gain_ratio={g2}"]) == 0
    text = capsys.readouterr().out
    assert "tee credibility: largest eps" in text and "beyond the credible range" in text
    assert main(["simulate", "--frequency", "20", "--command", "100", "--set", f"valve2_gain_ratio={g2}",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    e = _eps_of(BASE, int(command_table(20, 100).counts.max()), max(1.0, float(g2)))
    assert out["tee"]["tee_eps"] == pytest.approx(e, abs=1e-6)
    assert out["runs"]["dual"]["tee"]["credible"] is False and out["runs"]["ideal"]["tee"]["tee_eps"] == 0.0


def test_one_valve_lagging_the_other_is_read_at_both_sides_of_each_sample():
    p = BASE.with_updates(valve2_lag=1e-3)
    dual = simulate_batch([run_spec(p, 20, 100, "dual")])[0]
    assert dual.tee_eps == pytest.approx(_eps_of(p, int(command_table(20, 100).counts.max())), rel=1e-12)
    assert 0.5 < dual.tee_head < simulate_batch([run_spec(BASE, 20, 100, "dual")])[0].tee_head
