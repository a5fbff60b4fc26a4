"""``rig study envelope``: the dual-valve operating envelope over a grid of RigParams fields.

Every grid point (the product of the varied fields' values) is run single and dual at every
frequency x command; each row holds the varied fields, ``frequency_hz``, ``command_pct``, the
paper's metrics from ``rig.model.metrics.point_metrics`` and a ``status`` ("ok", or why the
metrics are NaN: an end stop, a diverged run), and ``reachable_single_mm`` /
``reachable_dual_mm``: the harmonic-1 amplitude that grid point reaches at that frequency
with 100 % command (NaN where that run fails), the most a target-amplitude sweep can ask
for there (rig.model.target; docs/service.md, "Target amplitudes").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from rig.model.params import RigParams
from rig.model.target import full_command_amplitudes
from rig.study.runner import METRICS, Progress, run_pairs
from rig.study.spec import Axis, PointSpecs, check_axes, params_at

REACHABLE = ("reachable_single_mm", "reachable_dual_mm")


@dataclass
class EnvelopeResult:
    axes: list[Axis]
    points: list[tuple[float, float]]  # (frequency_hz, command_pct)
    grid: list[tuple[float, ...]]  # the varied fields' values of every grid point
    values: np.ndarray  # (grid points, points, METRICS)
    status: list[str]  # per (grid point, point), row order
    reachable: np.ndarray | None = None  # (grid points, points, 2): single, dual h1 amplitude at 100 % [mm]

    @property
    def columns(self) -> list[str]:
        return [a.name for a in self.axes] + ["frequency_hz", "command_pct", *METRICS, *REACHABLE, "status"]

    def rows(self) -> list[list]:
        out = []
        k = 0
        reach = self.reachable if self.reachable is not None else np.full(self.values.shape[:2] + (2,), np.nan)
        for g, vals, rs in zip(self.grid, self.values, reach):
            for (f, c), m, r in zip(self.points, vals, rs):
                out.append([*g, f, c, *(float(x) for x in m), *(float(x) for x in r), self.status[k]])
                k += 1
        return out

    @property
    def failed(self) -> int:
        return sum(s != "ok" for s in self.status)


def grid_params(base: RigParams, axes: list[Axis]) -> tuple[list[tuple[float, ...]], list[RigParams]]:
    """Every combination of the axes' values, validated by RigParams before anything runs."""
    check_axes(axes)
    grid = list(itertools.product(*(a.values for a in axes)))
    names = [a.name for a in axes]
    return grid, [params_at(base, dict(zip(names, g))) for g in grid]


def envelope(base: RigParams, axes: list[Axis], frequencies: list[float], commands: list[float], executor,
             periods: int = 8, substeps: int = 10, progress: bool | Progress = True) -> EnvelopeResult:
    grid, params = grid_params(base, axes)
    points = [(f, c) for f in frequencies for c in commands]
    specs_of = PointSpecs(points, periods)
    specs_of(params[0])  # a frequency the table cannot play fails here, before any run
    prog = progress if isinstance(progress, Progress) else (Progress(2 * len(points) * len(grid), "envelope")
                                                            if progress else None)
    values, status = run_pairs(executor, params, specs_of, substeps, prog)
    if prog is not None:
        prog.done()
    full = full_command_amplitudes(params, list(dict.fromkeys(frequencies)), periods)  # (sets, freqs, 2)
    col = {f: i for i, f in enumerate(dict.fromkeys(frequencies))}
    reachable = full[:, [col[f] for f, _ in points], :]
    return EnvelopeResult(list(axes), points, grid, values, status, reachable)
