"""The decision rules of the diagnosis, tested directly (rig/diagnose/rules.py)."""

import math

import pytest

from rig.diagnose import rules


def test_first_cause_needs_thirty_percent_and_the_bic():
    assert rules.MIN_REDUCTION == 0.30
    assert rules.accept_first(10.0, 6.9, 100.0, 80.0).ok  # 31 %
    d = rules.accept_first(10.0, 7.1, 100.0, 80.0)  # 29 %
    assert not d.ok and "30 %" in d.reason
    assert not rules.accept_first(10.0, 1.0, 100.0, 97.0).ok  # the BIC does not agree
    assert not rules.accept_first(10.0, math.nan, 100.0, 50.0).ok


def test_further_cause_needs_a_clear_drop_something_left_and_the_bic():
    assert rules.accept_addition(10.0, 7.9, 100.0, 90.0).ok
    assert not rules.accept_addition(10.0, 8.1, 100.0, 90.0).ok  # < 20 %
    assert not rules.accept_addition(10.0, 5.0, 100.0, 96.0).ok  # BIC only 4 lower
    d = rules.accept_addition(1.9, 0.5, 100.0, 10.0)  # already at the noise
    assert not d.ok and "noise" in d.reason


def test_backward_elimination_uses_the_same_rules():
    assert rules.keep_member(10.0, 5.0, 100.0, 50.0, first=False).ok
    assert not rules.keep_member(10.0, 9.5, 100.0, 99.0, first=False).ok
    assert rules.keep_member(math.nan, 5.0, math.nan, 50.0, first=True, val_baseline=10.0, bic_baseline=100.0).ok


@pytest.mark.parametrize("before,after,worse", [(0.3, 0.7, True), (0.3, 0.6, False), (0.6, 2.0, False), (0.1, 0.4, False), (-0.2, -0.9, True)])
def test_worse_beyond_accuracy(before, after, worse):
    assert rules.worse_beyond_accuracy(before, after, 0.5) is worse


def test_verdicts():
    v = rules.verdict
    assert v(True, False, 0, math.nan, [], 9.0) == "agrees"
    assert v(False, True, 1, 0.9, [], 0.5) == "explained"
    assert v(False, True, 1, 0.9, [], 3.0) == "partly_explained"  # within accuracy but 3x the chain floor
    assert v(False, False, 2, 0.5, [], 5.0) == "partly_explained"
    assert v(False, False, 2, 0.29, [], 5.0) == "unexplained"
    assert v(False, True, 1, 0.99, ["amplitude at 5 Hz"], 0.5) == "unexplained"  # a worse metric never counts
    assert v(False, False, 0, math.nan, [], 9.0) == "unexplained"


def test_a_further_cause_that_only_does_what_a_chain_bias_would_is_not_named():
    import numpy as np

    f = np.array([8.0, 20.0, 35.0, 50.0] * 4)
    gain = np.zeros((16, 6))
    gain[:, 0] = 0.8  # +0.4 % everywhere, as a supply pressure 0.8 % high would do
    assert rules.chain_bias_like(gain, f).ok
    delay = np.zeros((16, 6))
    delay[:, 1] = -f * 360 * 15e-6 / 0.5  # a 15 us trigger latency: -0.27 deg at 50 Hz
    assert rules.chain_bias_like(delay, f).ok
    big = gain.copy()
    big[:, 0] = 1.2  # +0.6 %: beyond 3x the chain's gain constant
    d = rules.chain_bias_like(big, f)
    assert not d.ok and "+0.60 %" in d.reason
    shaped = gain.copy()
    shaped[f == 8.0, 0] += 1.5  # a low-frequency deficit (leakage-like) on top: not a chain bias
    assert not rules.chain_bias_like(shaped, f).ok
    h2 = gain.copy()
    h2[:, 2] = 0.8  # harmonic 2 changes by 0.4 % of the fundamental: no chain bias does that
    assert not rules.chain_bias_like(h2, f).ok
    assert not rules.chain_bias_like(np.full((16, 6), np.nan), f).ok
