"""A sweep's time left, one rule for the runner's progress and the stored sweep's view.

A point takes its nominal rig time (a single and a dual run of ``periods`` periods, which a real
rig plays at real time) plus an overhead of its own: homing, the table upload, waiting for the
exports, the model. Scaling the nominal time left by the pace so far (as before) counted that
overhead in proportion to run time, so the short high-frequency points at the end of the paper
grid came out about 40 % short. Here the overhead per point is learnt from the points done.
"""

from __future__ import annotations


def nominal_point_s(frequency_hz: float, periods: int, plc_period: float) -> float:
    """Rig time of one point: a single and a dual run of ``periods`` periods."""
    n = round(periods / (frequency_hz * plc_period))
    return 2 * n * plc_period


def eta_s(elapsed_s: float, rig_done_s: float, points_done: int, rig_left_s: float, points_left: int) -> float | None:
    """Seconds left: the nominal rig time left, plus the per-point overhead learnt from the
    ``points_done`` finished ones (their wall time ``elapsed_s`` beyond their nominal ``rig_done_s``)
    for each of the ``points_left``. When the points went faster than real time (an emulator
    with no time scale), the pace so far scales the nominal time left instead. None before a
    point has finished."""
    if points_done <= 0 or rig_done_s <= 0 or elapsed_s <= 0:
        return None
    if elapsed_s >= rig_done_s:
        overhead = (elapsed_s - rig_done_s) / points_done
        return max(rig_left_s + overhead * points_left, 0.0)
    return max(rig_left_s * elapsed_s / rig_done_s, 0.0)
