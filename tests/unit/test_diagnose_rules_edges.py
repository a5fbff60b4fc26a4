"""The diagnosis' decision rules at their edges: each threshold on both sides, every reason in
words, every non-finite input (rig/diagnose/rules.py; what `make mutate` found untested).

Two kinds of mutant cannot be killed here, and docs/reliability.md says why: ``red < 0.30`` vs
``<=`` (and 0.20), because no float ``1 - a/b`` equals the float 0.3 (or 0.2); and the
``WORSE_MARGIN`` clause of ``worse_beyond_accuracy``, which the other two clauses imply.
"""

import math

import numpy as np
import pytest

from rig.diagnose import rules

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize("before,after,expected", [(10.0, 5.0, 0.5), (10.0, 10.0, 0.0), (4.0, 5.0, -0.25),
                                                   (0.5, 0.25, 0.5), (1.0, 0.25, 0.75)])  # below 1 too
def test_reduction_is_the_fraction_below_before(before, after, expected):
    assert rules.reduction(before, after) == expected


@pytest.mark.parametrize("before,after", [(0.0, 1.0), (-2.0, 1.0), (NAN, 1.0), (1.0, NAN), (INF, 1.0), (1.0, INF)])
def test_reduction_is_undefined_without_a_positive_finite_before(before, after):
    assert math.isnan(rules.reduction(before, after))


def test_accept_first_says_why_in_words():
    assert rules.accept_first(10.0, 5.0, 100.0, 50.0) == rules.Decision(
        True, "validated error falls by 50.0 % and BIC by 50.0")
    assert rules.accept_first(10.0, 8.0, 100.0, 50.0) == rules.Decision(
        False, "validated error falls by 20.0 %, less than 30 %")
    assert rules.accept_first(10.0, 5.0, 100.0, 97.0) == rules.Decision(False, "BIC falls by 3.0, less than 6")
    d = rules.accept_first(0.0, 5.0, 100.0, 50.0)
    assert not d.ok and d.reason == "validated error falls by nan %, less than 30 %"


def test_accept_first_takes_a_bic_drop_of_exactly_six():
    assert rules.accept_first(10.0, 5.0, 100.0, 94.0).ok
    assert not rules.accept_first(10.0, 5.0, 100.0, 94.001).ok
    assert not rules.accept_first(10.0, 5.0, 100.0, 120.0).ok  # the BIC rose


def test_accept_addition_needs_something_left_to_explain():
    d = rules.accept_addition(2.0, 0.1, 100.0, 10.0)
    assert d == rules.Decision(False, "the set already fits to the noise (validated RMS 2.00 <= 2 noise units)")
    assert rules.accept_addition(2.001, 0.1, 100.0, 10.0).ok


def test_accept_addition_says_why_in_words():
    assert rules.accept_addition(10.0, 8.1, 100.0, 50.0) == rules.Decision(
        False, "validated error falls by 19.0 %, less than 20 %")
    assert rules.accept_addition(10.0, 5.0, 100.0, 96.0) == rules.Decision(False, "BIC falls by 4.0, less than 6")
    assert rules.accept_addition(10.0, 5.0, 100.0, 94.0) == rules.Decision(
        True, "validated error falls by 50.0 % and BIC by 6.0")
    assert not rules.accept_addition(10.0, 5.0, 100.0, 94.001).ok
    assert not rules.accept_addition(10.0, NAN, 100.0, 10.0).ok
    assert rules.accept_addition(10.0, 7.9, 100.0, 50.0).ok  # 21 %: above the 20 % of a further cause


def test_keep_member_judges_the_first_cause_against_the_baseline():
    # as the first cause: 50 % against the baseline passes, whatever the set without it was
    first = rules.keep_member(1.0, 5.0, 60.0, 50.0, first=True, val_baseline=10.0, bic_baseline=100.0)
    assert first == rules.accept_first(10.0, 5.0, 100.0, 50.0) and first.ok
    # as a further cause the same numbers meet a set that already fits to the noise
    later = rules.keep_member(1.0, 5.0, 60.0, 50.0, first=False, val_baseline=10.0, bic_baseline=100.0)
    assert later == rules.accept_addition(1.0, 5.0, 60.0, 50.0) and not later.ok
    assert not rules.keep_member(10.0, 5.0, 100.0, 50.0, first=True).ok  # no baseline given: nan




@pytest.mark.parametrize("before,after,worse", [
    (0.5, 2.0, True),  # exactly at the accuracy before
    (0.5001, 2.0, False),  # already beyond it before
    (0.0, 0.625, False),  # exactly 1.25 x the accuracy after: not beyond
    (0.0, 0.6251, True),
    (-0.5, 2.0, True), (0.5, -2.0, True),  # magnitudes
    (NAN, 2.0, False), (0.1, INF, False), (0.1, NAN, False),
])
def test_worse_beyond_accuracy_edges(before, after, worse):
    assert rules.worse_beyond_accuracy(before, after, 0.5) is worse


def test_verdict_edges():
    v = rules.verdict
    assert v(True, True, 3, 0.9, ["x"], 9.0) == "agrees"  # the baseline within accuracy decides first
    assert v(False, True, 1, 0.9, [], 2.0) == "explained"  # exactly 2 x the chain floor
    assert v(False, True, 1, 0.9, [], 2.001) == "partly_explained"
    assert v(False, True, 0, 0.9, [], 0.5) == "unexplained"  # within accuracy, but no cause
    assert v(False, True, 2, 0.9, ["phase at 40 Hz"], 0.5) == "unexplained"
    assert v(False, False, 1, 0.3, [], 0.5) == "partly_explained"  # exactly 30 %
    assert v(False, False, 1, 0.2999, [], 0.5) == "unexplained"
    assert v(False, False, 1, NAN, [], 0.5) == "unexplained"
    assert v(False, False, 1, INF, [], 0.5) == "unexplained"


# ---------------------------------------------------------------- chain_bias_like: what it refuses, and its words
NO_EFFECT = rules.Decision(False, "no finite effect to compare")


@pytest.mark.parametrize("effect,freqs", [
    ([0.8, 0, 0, 0, 0, 0], [20.0] * 6),  # one-dimensional: not one row per run
    ([[0.0] * 6 for _ in range(0)], []),  # no run at all
    (np.zeros((0, 6)), []),  # no run at all, in the effect's shape
    ([[0.8, 0, 0, 0, 0, 0]] * 3, [8.0, 20.0]),  # three runs, two frequencies
    ([[0.8, 0, 0, 0, 0, 0], [0.8, math.nan, 0, 0, 0, 0]], [8.0, 20.0]),
])
def test_chain_bias_like_refuses_what_is_not_one_finite_row_per_run(effect, freqs):
    assert rules.chain_bias_like(effect, freqs) == NO_EFFECT


def test_chain_bias_like_takes_one_run_and_whole_numbers():
    assert rules.chain_bias_like([[1, 0, 0, 0, 0, 0]], [20]) == rules.Decision(  # ints, as a caller may pass them
        False, "its effect is a gain of +0.50 % and a timing phase up to 0.00° with 0.00 tolerance units left: "
               "more than a bias of the chain")
    assert rules.chain_bias_like([[0.8, 0, 0, 0, 0, 0]], [20.0]) == rules.Decision(
        True, "its effect is a gain of +0.40 % and a timing phase up to 0.00° with 0.00 tolerance units left: "
              "a bias of the measurement chain would do the same")
    assert rules.chain_bias_like([[2, 0, 0, 0, 0, 0], [2, 0, 0, 0, 0, 0]], [8, 20]) == rules.Decision(
        False, "its effect is a gain of +1.00 % and a timing phase up to 0.00° with 0.00 tolerance units left: "
               "more than a bias of the chain")


# ---------------------------------------------------------------- chain_bias_like: each limit is inclusive, to the last bit
def _phase_deg_of(p: float, f: float) -> float:
    """The rule's phase figure for one run at ``f`` with a phase effect of ``p`` units, computed the
    rule's way (least squares c + b f), to check that the input lands on the limit bit for bit."""
    A = np.column_stack([np.ones(1), np.array([f])])
    coef, *_ = np.linalg.lstsq(A, np.array([p]), rcond=None)
    return float(np.max(np.abs(A @ coef))) * rules.ACCURACY_PHASE_DEG


def test_chain_bias_like_takes_a_gain_of_exactly_its_limit_and_not_one_bit_more():
    # 0.9 units x 100 x 0.005 is the float 0.45 exactly; the next float above 0.9 is not
    at, above = 0.9, math.nextafter(0.9, 1.0)
    assert at * 100 * rules.TOL_AMPLITUDE_FRACTION == rules.CHAIN_BIAS_GAIN_PCT
    assert above * 100 * rules.TOL_AMPLITUDE_FRACTION > rules.CHAIN_BIAS_GAIN_PCT
    assert rules.chain_bias_like([[at, 0, 0, 0, 0, 0]], [20.0]).ok
    assert rules.chain_bias_like([[-at, 0, 0, 0, 0, 0]], [20.0]).ok  # |gain|: a loss as much as a gain
    assert not rules.chain_bias_like([[above, 0, 0, 0, 0, 0]], [20.0]).ok


def test_chain_bias_like_takes_a_phase_of_exactly_its_limit_and_not_one_bit_more():
    # one run at 0 Hz: the fit c + b f is c = the effect itself, so 1 unit x 0.5° is 0.5° exactly
    at, above = 1.0, math.nextafter(1.0, 2.0)
    assert _phase_deg_of(at, 0.0) == rules.CHAIN_BIAS_PHASE_DEG
    assert _phase_deg_of(above, 0.0) > rules.CHAIN_BIAS_PHASE_DEG
    assert rules.chain_bias_like([[0, at, 0, 0, 0, 0]], [0.0]).ok
    assert not rules.chain_bias_like([[0, above, 0, 0, 0, 0]], [0.0]).ok


@pytest.mark.parametrize("column", [2, 3, 4, 5])
def test_chain_bias_like_takes_a_harmonic_left_of_exactly_its_limit_and_not_one_bit_more(column):
    # the harmonics' columns are left as they are: 0.5 units left is the limit itself
    def effect(x: float) -> list[list[float]]:
        row = [0.0] * 6
        row[column] = x
        return [row]
    assert rules.chain_bias_like(effect(rules.CHAIN_BIAS_SHAPE), [20.0]).ok
    assert rules.chain_bias_like(effect(-rules.CHAIN_BIAS_SHAPE), [20.0]).ok
    assert not rules.chain_bias_like(effect(math.nextafter(rules.CHAIN_BIAS_SHAPE, 1.0)), [20.0]).ok
