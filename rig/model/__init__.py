"""The dual-valve EHES model (spec model.md). All physics of the project lives here."""

import os as _os

# numba runs the parallel kernels on OpenMP threads (its "omp" layer). By default libgomp lets a
# worker that has finished spin on its core for a while before it sleeps, and the diagnosis makes
# a batch call every ~0.1 s with Python work between: the spinning thread took a core from that
# work the whole time (CPU = 2 x wall) and from anything else on the machine (the rig process's
# heartbeat, a second test worker). PASSIVE: an idle worker sleeps. `python -m bench ompwait`
# measures both in separate processes (libgomp reads the variable once, when numba loads it, at the
# first parallel call: it is set here, before any). A value the user set is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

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
