"""The dual-valve EHES model (spec model.md). All physics of the project lives here.

The names below load their module on first use (PEP 562): a process that needs only the
parameters, tables or metrics (the API process, the store, the parser) does not load numba and
the kernel. With rig.plc's names loaded the same way, importing rig.api.app took 0.90 CPU s and
127 MB (max RSS) before, 0.50 s and 60 MB after.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rig.lazy import lazy_names

# first, before any kernel can run: the thread pools beneath it (rig/model/threads.py says why)
from rig.model import threads as _threads  # noqa: F401 - it acts on import

_EXPORTS = {
    "metrics": ("Harmonics", "PointMetrics", "analysis_window", "fit_harmonics", "point_metrics"),
    "params": ("RigParams", "load_params", "make_params"),
    "simulate": ("Mode", "PointResult", "RigStepper", "RunSpec", "Trajectory", "run_spec", "simulate_batch",
                 "simulate_counts", "simulate_points", "simulate_table", "trajectory_harmonics"),
    "table": ("PointTable", "command_table", "counts_to_volts", "expand_table", "volts_to_counts"),
}
__all__ = [  # a literal, for the linters; tests/unit/test_lazy_names.py holds it to _EXPORTS
    "Harmonics", "PointMetrics", "analysis_window", "fit_harmonics", "point_metrics",
    "RigParams", "load_params", "make_params", "Mode", "PointResult", "RigStepper", "RunSpec",
    "Trajectory", "run_spec", "simulate_batch", "simulate_counts", "simulate_points",
    "simulate_table", "trajectory_harmonics", "PointTable", "command_table", "counts_to_volts",
    "expand_table", "volts_to_counts",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _EXPORTS)


if TYPE_CHECKING:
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
