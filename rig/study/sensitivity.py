"""``rig study sensitivity``: which parameters drive the spread of the bias gain and improvement.

Sobol first- and total-order indices (SALib's Saltelli-type sampling, ``SALib.sample.sobol``,
N (D + 2) parameter sets) with bootstrap confidence intervals, or Morris elementary effects
(N (D + 1) sets) as the cheap screen. Each parameter set is run single and dual at every
``--at`` point; the outputs are ``peak_bias_gain`` and ``improvement`` from
``rig.model.metrics.point_metrics``.

A Sobol index is only as sure as its interval: with few samples the bootstrap interval is wide
and an index may even come out slightly negative; both are reported, never clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.errors import ConfigError, RigError
from rig.model.params import RigParams
from rig.study.runner import METRICS, Progress, run_pairs
from rig.study.spec import Axis, PointSpecs, check_axes, params_at

OUTPUTS = ("peak_bias_gain", "improvement")
METHODS = ("sobol", "morris")
SOBOL_COLUMNS = ("S1", "S1_conf", "ST", "ST_conf")
MORRIS_COLUMNS = ("mu", "mu_star", "mu_star_conf", "sigma")


@dataclass
class SensitivityResult:
    method: str
    axes: list[Axis]
    points: list[tuple[float, float]]
    samples: int  # N given
    n_sets: int  # parameter sets run
    conf_level: float
    indices: dict  # (point index, output) -> {column: array over axes}
    output_std: dict  # (point index, output) -> std of the output over the sample

    @property
    def index_columns(self) -> tuple[str, ...]:
        return SOBOL_COLUMNS if self.method == "sobol" else MORRIS_COLUMNS

    @property
    def columns(self) -> list[str]:
        return ["method", "frequency_hz", "command_pct", "output", "parameter", "low", "high",
                *self.index_columns, "output_std", "samples", "runs"]

    def rows(self) -> list[list]:
        out = []
        for (k, name), idx in self.indices.items():
            f, c = self.points[k]
            for j, a in enumerate(self.axes):
                out.append([self.method, f, c, name, a.name, a.low, a.high,
                            *(float(idx[col][j]) for col in self.index_columns),
                            float(self.output_std[(k, name)]), self.samples, 2 * self.n_sets * len(self.points)])
        return out


def _salib(module: str):
    import importlib

    try:
        return importlib.import_module(f"SALib.{module}")
    except ImportError:
        raise ConfigError("rig study sensitivity needs SALib: pip install 'ehes-rig[study]'") from None


def _problem(axes: list[Axis]) -> dict:
    return {"num_vars": len(axes), "names": [a.name for a in axes], "bounds": [[a.low, a.high] for a in axes]}


def sample(method: str, axes: list[Axis], samples: int, seed: int, levels: int = 4) -> np.ndarray:
    """The parameter sets to run, one row each, columns in the order of ``axes``."""
    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    if samples < 2:
        raise ConfigError(f"--samples {samples}: need at least 2")
    problem = _problem(axes)
    if method == "sobol":
        sobol = _salib("sample.sobol")
        if samples & (samples - 1):
            raise ConfigError(f"--samples {samples}: Sobol sampling needs a power of 2 (e.g. "
                              f"{1 << max(1, math.ceil(math.log2(samples)))})")
        return sobol.sample(problem, samples, calc_second_order=False, seed=seed)
    morris = _salib("sample.morris")
    return morris.sample(problem, samples, num_levels=levels, seed=seed)


def analyse(method: str, axes: list[Axis], x: np.ndarray, y: np.ndarray, resamples: int, conf_level: float,
            seed: int, levels: int = 4) -> dict:
    problem = _problem(axes)
    if method == "sobol":
        si = _salib("analyze.sobol").analyze(problem, y, calc_second_order=False, num_resamples=resamples, conf_level=conf_level,
                           seed=seed)
    else:
        si = _salib("analyze.morris").analyze(problem, x, y, num_resamples=resamples, conf_level=conf_level, num_levels=levels,
                            seed=seed)
    cols = SOBOL_COLUMNS if method == "sobol" else MORRIS_COLUMNS
    return {c: np.asarray(si[c], dtype=float) for c in cols}


def sensitivity(base: RigParams, axes: list[Axis], points: list[tuple[float, float]], samples: int, executor,
                method: str = "sobol", seed: int = 0, resamples: int = 1000, conf_level: float = 0.95,
                levels: int = 4, periods: int = 8, substeps: int = 10,
                progress: bool | Progress = True) -> SensitivityResult:
    check_axes(axes)
    if not 0 < conf_level < 1:
        raise ConfigError(f"--conf {conf_level:g}: must be between 0 and 1")
    x = sample(method, axes, samples, seed, levels)
    names = [a.name for a in axes]
    params = [params_at(base, dict(zip(names, (float(v) for v in row)))) for row in x]
    specs_of = PointSpecs(points, periods)
    prog = progress if isinstance(progress, Progress) else (Progress(2 * len(points) * len(params), "sensitivity")
                                                            if progress else None)
    values, status = run_pairs(executor, params, specs_of, substeps, prog)
    if prog is not None:
        prog.done()
    bad = [i for i, s in enumerate(status) if s != "ok"]
    if bad:
        i = bad[0]
        where = ", ".join(f"{n}={v:g}" for n, v in zip(names, x[i // len(points)]))
        f, c = points[i % len(points)]
        raise RigError(f"{len(bad)} of {len(status)} sample points failed, e.g. at {where}, {f:g} Hz / {c:g} %: "
                       f"{status[i]}; narrow the ranges")
    indices, spread = {}, {}
    for k in range(len(points)):
        for name in OUTPUTS:
            y = values[:, k, METRICS.index(name)]
            spread[(k, name)] = float(np.std(y))
            if not spread[(k, name)] > 0:  # a constant output has no variance to apportion
                indices[(k, name)] = {col: np.full(len(axes), np.nan) for col in
                                      (SOBOL_COLUMNS if method == "sobol" else MORRIS_COLUMNS)}
                continue
            indices[(k, name)] = analyse(method, axes, x, y, resamples, conf_level, seed, levels)
    return SensitivityResult(method, list(axes), list(points), samples, len(params), conf_level, indices, spread)
