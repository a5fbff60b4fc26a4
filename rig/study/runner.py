"""Run the single and dual runs of many parameter sets through an executor and reduce each pair
with ``rig.model.metrics.point_metrics`` as the results stream in; progress on stderr."""

from __future__ import annotations

import math
import sys
import time
from contextlib import closing
from typing import Sequence, TextIO

import numpy as np

from rig.errors import RigError, SimulationError
from rig.model.metrics import point_metrics
from rig.model.params import RigParams
from rig.study.spec import PointSpecs

METRICS = ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain", "bias_gain_max", "bias_gain_min")


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """``runs done/total (pct), runs/s, ETA`` on stderr: redrawn in place on a terminal, else a
    line every ``every_s`` seconds. ``done`` closes the line with the elapsed time."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None, every_s: float | None = None):
        self.total, self.label = total, label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s if every_s is not None else (0.5 if self.tty else 10.0)
        self.t0 = time.monotonic()
        self._last = -math.inf
        self.count = 0

    def __call__(self, done: int, total: int | None = None) -> None:
        self.count = done
        now = time.monotonic()
        if now - self._last < self.every_s and done < self.total:
            return
        self._last = now
        elapsed = now - self.t0
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.inf
        pct = 100.0 * done / self.total if self.total else 100.0
        text = f"{self.label}: {done}/{self.total} runs ({pct:.0f} %), {rate:.0f} runs/s, ETA {_clock(eta)}"
        if self.tty:
            self.stream.write("\r" + text.ljust(78))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
        self.stream.write(f"{self.label}: {self.count}/{self.total} runs in {_clock(time.monotonic() - self.t0)}\n")
        self.stream.flush()


def pair_metrics(pair: list) -> tuple[tuple[float, ...] | None, str]:
    """(METRICS values, "ok") of a [single, dual] pair of results, or (None, why not).
    Runs on the worker that simulated the pair (see Executor.as_completed's ``reduce``)."""
    single, dual = pair
    for name, r in (("single", single), ("dual", dual)):
        if isinstance(r, SimulationError):
            return None, f"{name} run: {r}"
    try:
        m = point_metrics(single, dual).summary()
    except RigError as err:
        return None, str(err)
    return tuple(float(m[k]) for k in METRICS), "ok"


def run_pairs(executor, param_sets: Sequence[RigParams], specs_of: PointSpecs, substeps: int,
              progress: Progress | None = None) -> tuple[np.ndarray, list[str]]:
    """Metrics of every (parameter set, point): array (sets, points, len(METRICS)) and a status
    per (set, point) in the same order, "ok" or why the metrics are NaN."""
    n_points = len(specs_of.points)
    specs = [s for p in param_sets for s in specs_of(p)]
    n_pairs = len(param_sets) * n_points
    values = np.full((n_pairs, len(METRICS)), np.nan)
    status = [""] * n_pairs
    done = 0
    with closing(executor.as_completed(specs, substeps, raise_errors=False, reduce=pair_metrics, group=2)) as stream:
        for start, chunk in stream:
            for j, (vals, why) in enumerate(chunk):
                status[start + j] = why
                if vals is not None:
                    values[start + j] = vals
            done += 2 * len(chunk)
            if progress is not None:
                progress(done, len(specs))
    if not all(status):  # pragma: no cover - every pair is returned exactly once
        raise RigError(f"{status.count('')} pairs did not come back")
    return values.reshape(len(param_sets), n_points, len(METRICS)), status
