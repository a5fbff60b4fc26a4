"""Simulating the measured runs for a parameter set, and the lockstep driver of many fits.

``Evaluator.evaluate(assignments)`` simulates the measured runs (or a subset)
for each assignment {RigParams field: value} in as few batch calls as
possible and returns their residuals, weighted by the chain's noise
(noise.py). Fits are generators that yield lists of requests and receive the
evaluations; ``drive`` runs many of them in lockstep so every batch keeps
both cores busy.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Generator, Sequence

import numpy as np

from rig.errors import ConfigError
from rig.model.params import RigParams
from rig.model.simulate import RunSpec, run_spec
from rig.diagnose.executor import run_batch, substeps_for
from rig.diagnose.residuals import PENALTY, MeasuredRun, residual

BATCH_RUNS = 800  # runs per batch call (memory: a few hundred MB at most)


@dataclass
class Eval:
    """The model at one assignment, on a set of measured runs."""

    assignment: dict
    runs: list[int]
    R: np.ndarray  # (len(runs), 6) residual in tolerance units
    Rw: np.ndarray  # the same in units of the chain's noise
    harmonics: list
    valid: bool  # every run simulated (no end stop, no divergence)

    @property
    def ss(self) -> float:
        return float(np.sum(self.Rw**2)) if self.valid else float("inf")


@dataclass
class Request:
    assignment: dict
    runs: list[int] | None = None  # None: all runs


def _key(assignment: dict, runs) -> tuple:
    return (tuple(sorted((k, float(f"{v:.12g}")) for k, v in assignment.items())), None if runs is None else tuple(runs))


# model runs done by every Evaluator of this process so far (read, never reset, by the CLI's progress line)
MODEL_RUNS_DONE = [0]


class Evaluator:
    def __init__(self, runs: Sequence[MeasuredRun], params: RigParams, W: np.ndarray):
        self.runs = list(runs)
        self.params = params
        self.W = W
        self.n = len(self.runs)
        self.templates: list[RunSpec] = [run_spec(params, r.frequency_hz, r.command_pct, r.mode, r.periods) for r in runs]
        self.cache: dict[tuple, Eval] = {}
        self.model_runs = 0
        self.calls = 0
        self.wall_s = 0.0

    def params_for(self, assignment: dict) -> RigParams | None:
        try:
            return self.params.with_updates(**assignment) if assignment else self.params
        except ConfigError:
            return None

    def evaluate(self, requests: Sequence[Request]) -> list[Eval]:
        t0 = time.perf_counter()
        out: list[Eval | None] = [None] * len(requests)
        todo: dict[tuple, list[int]] = {}
        for i, rq in enumerate(requests):
            k = _key(rq.assignment, rq.runs)
            if k in self.cache:
                out[i] = self.cache[k]
            else:
                todo.setdefault(k, []).append(i)
        # group the runs to simulate by substeps
        groups: dict[int, list[tuple[tuple, int, RunSpec]]] = {}
        pending: dict[tuple, tuple[Request, list, RigParams | None]] = {}
        for k, idx in todo.items():
            rq = requests[idx[0]]
            runs = list(range(self.n)) if rq.runs is None else list(rq.runs)
            p = self.params_for(rq.assignment)
            results: list = [ConfigError("invalid parameters")] * len(runs)
            pending[k] = (rq, results, p)
            if p is None:
                continue
            ss = substeps_for(p)
            for pos, i in enumerate(runs):
                groups.setdefault(ss, []).append((k, pos, dataclasses.replace(self.templates[i], params=p)))
        for ss, items in groups.items():
            items.sort(key=lambda x: x[2].n_samples)  # similar lengths in one call
            for a in range(0, len(items), BATCH_RUNS):
                part = items[a : a + BATCH_RUNS]
                hs = run_batch([s for _, _, s in part], ss)
                self.calls += 1
                self.model_runs += len(part)
                MODEL_RUNS_DONE[0] += len(part)  # what a progress line on a terminal shows (rig.diagnose.cli)
                for (k, pos, _), h in zip(part, hs):
                    pending[k][1][pos] = h
        for k, (rq, results, p) in pending.items():
            runs = list(range(self.n)) if rq.runs is None else list(rq.runs)
            R = np.stack([residual(self.runs[i].harmonics, h) for i, h in zip(runs, results)]) if runs else np.zeros((0, 6))
            valid = p is not None and not any(isinstance(h, Exception) for h in results) and not np.any(np.abs(R) >= PENALTY)
            ev = Eval(dict(rq.assignment), runs, R, R * self.W[runs], list(results), valid)
            self.cache[k] = ev
            for i in todo[k]:
                out[i] = ev
        self.wall_s += time.perf_counter() - t0
        return out  # type: ignore[return-value]


Fit = Generator[list[Request], list[Eval], object]


def drive(fits: Sequence[Fit], evaluator: Evaluator) -> list:
    """Run generator fits in lockstep: each round simulates every fit's requests in one go."""
    gens = list(fits)
    results: list = [None] * len(gens)
    pending: dict[int, list[Request]] = {}
    for i, g in enumerate(gens):
        try:
            pending[i] = next(g)
        except StopIteration as stop:
            results[i] = stop.value
    while pending:
        flat = [(i, rq) for i, rqs in pending.items() for rq in rqs]
        evs = evaluator.evaluate([rq for _, rq in flat])
        by_fit: dict[int, list[Eval]] = {}
        for (i, _), ev in zip(flat, evs):
            by_fit.setdefault(i, []).append(ev)
        nxt: dict[int, list[Request]] = {}
        for i in pending:
            try:
                nxt[i] = gens[i].send(by_fit.get(i, []))
            except StopIteration as stop:
                results[i] = stop.value
        pending = nxt
    return results
