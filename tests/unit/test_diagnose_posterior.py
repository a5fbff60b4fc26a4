"""Probabilities of cause sets (rig/diagnose/posterior.py), readings that separate them
(experiment.readings) and the forward step's choice of what to fit (search._to_fit): issue 27,
classes 3 and 4. No simulation: residuals are made up with known sums of squares."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from rig.diagnose import posterior as pst
from rig.diagnose.residuals import CHAIN


@dataclass
class _Ev:
    R: np.ndarray
    valid: bool = True


@dataclass
class _C:
    name: str


@dataclass
class _Fit:
    causes: tuple
    z: np.ndarray
    ev: _Ev

    @property
    def k(self) -> int:
        return len(self.z)


N_RUNS = 36


def _fit(names, ss_per_obs: float, k: int | None = None, seed: int = 0) -> _Fit:
    """A fit whose residual, weighted by noise + chain floor (sigma 0 here), has SS = ss_per_obs * n."""
    g = np.random.default_rng(seed).normal(size=(N_RUNS, 6))
    g *= math.sqrt(ss_per_obs * g.size / np.sum(g**2))
    r = g * CHAIN[None, :]  # in tolerance units; the posterior divides by the chain floor again
    k = len(names) if k is None else k
    return _Fit(tuple(_C(n) for n in names), np.zeros(k), _Ev(r))


SIGMA0 = np.zeros((N_RUNS, 6))


def test_look_alikes_that_fit_equally_share_the_probability():
    fits = [_fit((), 40.0), _fit(("supply_pressure",), 1.0, seed=1), _fit(("sensor_gain",), 1.0, seed=2),
            _fit(("leakage",), 9.0, seed=3)]
    post = pst.posterior(fits, SIGMA0)
    assert sum(s.probability for s in post) == pytest.approx(1.0)
    p = {s.names: s.probability for s in post}
    # both fit to the noise (SS floored at n): the same BIC, half each
    assert p[("supply_pressure",)] == pytest.approx(0.5, abs=1e-6)
    assert p[("sensor_gain",)] == pytest.approx(0.5, abs=1e-6)
    assert p[("leakage",)] < 1e-50 and p[()] < 1e-50
    riv = pst.rivals(post, ("supply_pressure",))
    assert [s.names for s in riv] == [("sensor_gain",)]


def test_odds_follow_the_bic_and_the_factor_decides_ambiguity():
    n = N_RUNS * 6
    # SS ratio e^(2 ln 10 / n) -> BIC apart by 2 ln 10 -> odds 10 : 1 (inside the factor 20)
    close = math.exp(2 * math.log(10.0) / n)
    far = math.exp(2 * math.log(100.0) / n)  # odds 100 : 1, outside
    fits = [_fit(("a",), 2.0), _fit(("b",), 2.0 * close, seed=1), _fit(("c",), 2.0 * far, seed=2)]
    post = pst.posterior(fits, SIGMA0)
    p = {s.names[0]: s.probability for s in post}
    assert p["a"] / p["b"] == pytest.approx(10.0, rel=1e-6)
    assert p["a"] / p["c"] == pytest.approx(100.0, rel=1e-6)
    assert [s.names for s in pst.rivals(post, ("a",))] == [("b",)]
    assert pst.marginal(post, "a") == pytest.approx(p["a"])


def test_nested_sets_are_not_rivals_and_parameters_cost():
    fits = [_fit(("a",), 1.0), _fit(("a", "b"), 1.0, seed=1), _fit(("c", "d"), 1.0, seed=2)]
    post = pst.posterior(fits, SIGMA0)
    p = {s.names: s.probability for s in post}
    # the same fit with one parameter more: odds n^(1/2) to 1
    assert p[("a",)] / p[("a", "b")] == pytest.approx(math.sqrt(N_RUNS * 6), rel=1e-6)
    # (a, b) is nested: not a rival; (c, d) fits as well with one parameter more: 14.7 : 1, inside 20
    assert [r.names for r in pst.rivals(post, ("a",))] == [("c", "d")]
    assert pst.rivals(post, ("a",), factor=10.0) == []


def test_measured_noise_tempers_the_odds():
    """Residuals that the chain's floor tells apart give odds; the same residuals in a sweep
    three times noisier are both within the noise: even odds."""
    fits = [_fit(("a",), 6.0), _fit(("b",), 8.0, seed=1)]
    quiet = {s.names: s.probability for s in pst.posterior(fits, SIGMA0)}
    noisy = {s.names: s.probability for s in pst.posterior(fits, np.full((N_RUNS, 6), 3.0) * CHAIN[None, :])}
    assert quiet[("a",)] > 0.999
    assert noisy[("a",)] == pytest.approx(0.5)


def test_a_supply_gauge_separates_supply_pressure_from_sensor_gain():
    from rig.diagnose.experiment import readings
    from rig.model import load_params

    p = load_params()
    lead = [(("supply_pressure",), {"supply_pressure": 0.88 * p.supply_pressure}, 0.6),
            (("sensor_gain",), {"sensor_gain": 0.94 * p.sensor_gain}, 0.4)]
    got = readings(p, lead)
    names = [r["reading"] for r in got]
    assert set(names) == {"supply_pressure", "sensor_gain"}
    sup = next(r for r in got if r["reading"] == "supply_pressure")
    assert sup["difference_units"] == pytest.approx(12.0, rel=1e-6)
    assert "gauge" in sup["why"] and "0.6" in sup["why"]
    # explanations that agree on every reading: nothing to read
    assert readings(p, [(("a",), {}, 0.5), (("b",), {}, 0.5)]) == []


def test_the_forward_step_fits_what_screening_puts_first_whatever_the_surrogate_says():
    from types import SimpleNamespace

    from rig.diagnose.search import Search

    s = Search.__new__(Search)
    s.per_step, s.n_obs = 3, 100
    s.base = SimpleNamespace(validated_w=lambda: 50.0)
    causes = [SimpleNamespace(name=f"c{i}") for i in range(8)]
    # the surrogate ranks c0..c7; c7 (a payload mass, say) is last on it but best on its own screening
    ranked = [(1000.0 * (i + 1), c, 0.0) for i, c in enumerate(causes)]
    screens = {c.name: SimpleNamespace(val_w=40.0 - i) for i, c in enumerate(causes)}
    screens["c7"].val_w = 5.0
    got = [r[1].name for r in s._to_fit(ranked, screens)]
    assert got[:3] == ["c0", "c1", "c2"] and "c7" in got and "c6" in got
    assert len(got) <= 6
