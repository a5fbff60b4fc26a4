"""The diagnosis' practical threshold, on synthetic numbers (issue 17).

An extension is named only if it cuts the validated error of the baseline by at least 30 %
(the issue's rule). These tests take the rule through ``significant_reduction`` and the
reduction ``_reduction(before, after)`` it is applied to, so a change of the threshold (30 % -> 3 %)
or of the comparison fails here without a single simulation.
"""

from __future__ import annotations

import math

import pytest

from rig.diagnose.diagnosis import _reduction, significant_reduction


@pytest.mark.parametrize("before,after,named", [
    (1.0, 0.70, True),     # exactly 30 %: enough
    (2.0, 1.0, True),      # 50 %
    (1.0, 0.0, True),      # the extension explains everything
    (1.0, 0.701, False),   # 29.9 %: not enough
    (1.0, 0.95, False),    # 5 %: a small gain is no diagnosis
    (1.0, 0.969, False),   # 3.1 %
    (1.0, 1.0, False),     # no gain
    (1.0, 1.5, False),     # worse than the baseline
])
def test_an_extension_is_named_only_from_a_30_percent_cut(before, after, named):
    red = _reduction(before, after)
    assert red == pytest.approx(100 * (1 - after / before))
    assert significant_reduction(red) is named


@pytest.mark.parametrize("before,after", [(0.0, 0.0), (math.nan, 0.5), (1.0, math.inf), (math.inf, 1.0)])
def test_an_undefined_reduction_never_names_a_cause(before, after):
    red = _reduction(before, after)
    assert math.isnan(red)
    assert significant_reduction(red) is False


def test_exactly_the_threshold_is_enough():
    assert significant_reduction(30.0) is True
    assert significant_reduction(math.nextafter(30.0, 0.0)) is False
