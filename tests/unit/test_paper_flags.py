"""``rig paper`` flags its misses against the paper in its own table (issue 24): gain_d against
±0.52 and Fig. 10 at 20 % command miss; gain_s and the abstract's 50–70 % agree."""

from __future__ import annotations

import pytest

from rig.model.paper import FIGURE_TOLERANCE, flag_text, paper_flag


@pytest.mark.parametrize("paper, ours, tol, how, agrees, off", [
    ((-0.52, 0.52), (-0.659, 0.633), 0.05, "ends", False, 0.139),  # Fig. 5 gain_d as docs/model.md reports it
    ((0.30, 0.46), (0.037, 0.396), 0.05, "ends", False, 0.263),  # Fig. 10 at 20 Hz
    ((-1.0, 1.0), (-0.999, 1.0), 0.05, "ends", True, 0.001),
    ((0.50, 0.70), (0.640, 0.653), 0.005, "within", True, 0.0),  # the abstract: ours inside
    ((0.50, 0.70), (0.45, 0.653), 0.005, "within", False, 0.05),
    ((0.30, 0.46), (0.30, 0.51), 0.05, "ends", True, 0.05),  # on the tolerance: agrees
])
def test_a_range_agrees_or_misses_by_how_much(paper, ours, tol, how, agrees, off):
    f = paper_flag(paper, ours, tol, how)
    assert f["agrees"] is agrees and f["off_by"] == pytest.approx(off, abs=1e-9)
    assert ("MISS" in flag_text(f)) is (not agrees)


def test_an_unknown_check_is_refused():
    with pytest.raises(ValueError, match="ends"):
        paper_flag((0, 1), (0, 1), FIGURE_TOLERANCE, "inside")
