"""The dual-valve EHES model (spec model.md). All physics of the project lives here."""

# first, before any kernel can run: the thread pools beneath it (rig/model/threads.py says why)
from rig.model import threads as _threads  # noqa: F401 - it acts on import

from rig.model.metrics import Harmonics, PointMetrics, analysis_window, fit_harmonics, point_metrics
from rig.model.params import RigParams, load_params, make_params
from rig.model.simulate import (
    Mode,
    PointResult,
    RigStepper,
    RunSpec,
    Trajectory,
    run_spec,
    simulate_batch,
    simulate_counts,
    simulate_points,
    simulate_table,
    trajectory_harmonics,
)
from rig.model.table import PointTable, command_table, counts_to_volts, expand_table, volts_to_counts

__all__ = [
    "Harmonics", "PointMetrics", "analysis_window", "fit_harmonics", "point_metrics",
    "RigParams", "load_params", "make_params", "Mode", "PointResult", "RigStepper", "RunSpec",
    "Trajectory", "run_spec", "simulate_batch", "simulate_counts", "simulate_points",
    "simulate_table", "trajectory_harmonics", "PointTable", "command_table", "counts_to_volts",
    "expand_table", "volts_to_counts",
]
