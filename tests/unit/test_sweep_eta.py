"""The time left learns the per-point overhead from the points done (issue 24: the ETA came out
about 40 % low on the paper grid, its short high-frequency points all overhead)."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import pytest

from rig.sweep.eta import eta_s, nominal_point_s
from rig.api.views import progress_of

PLC = 0.001
FREQS = [5.0 * k for k in range(1, 11)]
GRID = [(f, c) for f in FREQS for c in (20.0, 40.0, 60.0, 80.0, 100.0)]  # the demo's order
OVERHEAD_S = 3.0  # homing, upload, exports: the same whatever the frequency


def _wall(f):
    return nominal_point_s(f, 8, PLC) + OVERHEAD_S


def test_after_the_slow_points_the_time_left_is_right():
    done, left = GRID[:20], GRID[20:]
    elapsed = sum(_wall(f) for f, _ in done)
    truth = sum(_wall(f) for f, _ in left)
    rig_done = sum(nominal_point_s(f, 8, PLC) for f, _ in done)
    rig_left = sum(nominal_point_s(f, 8, PLC) for f, _ in left)
    got = eta_s(elapsed, rig_done, len(done), rig_left, len(left))
    assert got == pytest.approx(truth, rel=1e-9)
    old = rig_left * elapsed / rig_done  # the rule before: the overhead in proportion to run time
    assert old < 0.7 * truth  # what the issue saw (about 40 % low)


def test_faster_than_real_time_scales_by_the_pace():
    assert eta_s(1.0, 10.0, 5, 20.0, 10) == pytest.approx(2.0)
    assert eta_s(0.0, 10.0, 5, 20.0, 10) is None and eta_s(5.0, 10.0, 0, 20.0, 10) is None


def test_the_stored_sweeps_view_uses_the_same_rule():
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    t, points = t0, []
    for i, (f, c) in enumerate(GRID):
        state = "done" if i < 20 else "running" if i == 20 else "pending"
        if state == "done":
            t = t + timedelta(seconds=_wall(f))
        points.append({"index": i, "frequency_hz": f, "command_pct": c, "state": state, "runs": [],
                       "updated_at": t.isoformat() if state == "done" else t0.isoformat()})
    raw = {"state": "running", "points": points, "request": {"periods": 8}, "started_at": t0.isoformat()}
    pr = progress_of(raw, PLC)
    truth = sum(_wall(f) for f, _ in GRID[20:])
    assert pr.eta_s == pytest.approx(truth, abs=0.1)
