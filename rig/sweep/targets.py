"""Target-amplitude sweeps: which point the runner measures next, and what each reached.

A target is (frequency, amplitude in mm) on one run (``valves``: dual or single). Its first
point plays the command the active model gives (rig.model.target.plan); every point is a
whole ordinary point, single and dual, stored as usual. When the target run's measured
harmonic-1 amplitude is off by more than the tolerance, the next point at the corrected
command (rig.model.target.correct: the model's Jacobian scaled by measured/predicted) is
added to the sweep right after it, up to ``target_max_runs``; a target that does not converge
ends with its last point ``failed``, saying why. Each point's record (``target`` in the sweep
resource) holds its target, its attempt, what it achieved and the outcome.

The runner sees two calls: ``next()`` for the point to run, and ``measured()`` / ``failed()``
after it; a command sweep's queue (``CommandQueue``) is the fixed grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.model.params import RigParams
from rig.model.target import Plan, Unreachable, correct, end_stop_runs, local_model, plan
from rig.protocol.request import SweepRequest, SweepRequestError

TARGET_OUTCOMES = ("pending", "reached", "corrected", "missed", "failed")


def plan_targets(params: RigParams, request: SweepRequest) -> list[Plan]:
    """Every target's first command, before anything moves: a target the rig cannot reach
    refuses the whole request, naming the point and the limit (422)."""
    plans = []
    for i, (f, a) in enumerate(request.points()):
        try:
            plans.append(plan(params, f, a, request.valves, request.periods))
        except Unreachable as err:
            raise SweepRequestError(f"target {i} ({a:g} mm at {f:g} Hz, {request.valves}) is unreachable: "
                                    f"limit '{err.limit}': {err}") from None
        except (ValueError, ArithmeticError) as err:
            raise SweepRequestError(f"target {i} ({a:g} mm at {f:g} Hz): the model cannot plan it: {err}") from None
    return plans


def check_command_grid(params: RigParams, request: SweepRequest) -> None:
    """A command sweep's envelope check, before anything moves: the model runs the largest
    command of each frequency, single and dual, for the whole run (``periods``: the asymmetric
    cylinder's mean drifts, so a long run reaches the end cap where a short one does not).
    A grid that the model drives into the end stop refuses the whole request (422), naming
    every such run; the rig's own end-stop trip stays the last guard, not the plan."""
    hits = end_stop_runs(params, request.points(), request.periods)
    if hits:
        runs = "; ".join(f"{f:g} Hz {c:g} % {valves}" for f, c, valves, _ in hits)
        raise SweepRequestError(
            f"the model drives {len(hits)} run(s) of this grid into the end stop with {request.periods} "
            f"periods a run: {runs} ({hits[0][3]}); use fewer periods or a lower command there")


@dataclass
class Item:
    """One point to run: its sweep index, frequency, command and store id; ``target`` for a target sweep."""

    index: int
    frequency_hz: float
    command_pct: float
    point_id: int
    target: int | None = None


class CommandQueue:
    """A command sweep: the grid as created, in order."""

    def __init__(self, points: list[tuple[float, float]], point_ids: list[int]):
        self._items = [Item(i, f, c, pid) for i, ((f, c), pid) in enumerate(zip(points, point_ids))]
        self._next = 0

    @property
    def total(self) -> int:
        return len(self._items)

    def next(self) -> Item | None:
        if self._next >= len(self._items):
            return None
        self._next += 1
        return self._items[self._next - 1]

    def measured(self, item: Item, harmonics: dict) -> str | None:
        """Nothing follows from a command point's measurement."""
        return None

    def failed(self, item: Item, reason: str) -> None:
        """A failed command point is final."""


class TargetQueue:
    """A target sweep: each target's points, one after another, corrected from what was measured."""

    def __init__(self, store, sweep_id: int, request: SweepRequest, params: RigParams, plans: list[Plan],
                 point_ids: list[int]):
        self.store, self.sweep_id, self.request, self.params = store, sweep_id, request, params
        self.plans = plans
        self.valves = request.valves
        self.tolerance = request.target_tolerance_pct / 100.0
        self.max_runs = request.target_max_runs
        self._first = [Item(i, p.frequency_hz, p.command_pct, pid, i) for i, (p, pid) in enumerate(zip(plans, point_ids))]
        self._pending: list[Item] = list(self._first)
        self._count = len(point_ids)  # points in the sweep: the next added one's index
        self._runs: dict[int, list[tuple[float, float]]] = {i: [] for i in range(len(plans))}  # (command, measured)
        for item in self._first:
            self._record(item, 1, None, "pending")

    @property
    def total(self) -> int:
        return self._count

    def next(self) -> Item | None:
        return self._pending.pop(0) if self._pending else None

    @staticmethod
    def _t(item: Item) -> int:
        if item.target is None:
            raise ValueError(f"point {item.index} is no point of a target")
        return item.target

    def _record(self, item: Item, attempt: int, achieved: float | None, outcome: str, note: str | None = None) -> dict:
        t = self._t(item)
        target = self.plans[t].amplitude_mm
        rec = {
            "target_index": item.target,
            "amplitude_mm": target,
            "valves": self.valves,
            "command_pct": item.command_pct,
            "attempt": attempt,
            "iterations": attempt,
            "max_runs": self.max_runs,
            "tolerance_pct": self.tolerance * 100,
            "achieved_mm": achieved,
            "error_pct": None if achieved is None else (achieved - target) / target * 100,
            "outcome": outcome,
            "predicted_mm": self.plans[t].predicted_mm if attempt == 1 else None,
        }
        if note:
            rec["note"] = note
        self.store.set_point_target(item.point_id, rec)
        return rec

    def measured(self, item: Item, harmonics: dict) -> str | None:
        """Record what the point reached (its runs' measured harmonics, {valves: Harmonics}); queue
        the corrected point if it is off target. Returns the failure reason when the target is
        given up (the point then ends failed)."""
        t = self._t(item)
        runs = self._runs[t]
        achieved = float(harmonics[self.valves].amplitude(1) * 1e3)
        runs.append((item.command_pct, achieved))
        attempt = len(runs)
        target = self.plans[t].amplitude_mm
        error = (achieved - target) / target
        if abs(error) <= self.tolerance:
            self._record(item, attempt, achieved, "reached")
            return None
        if attempt >= self.max_runs:
            reason = (f"target {target:g} mm ({self.valves}) not reached in {attempt} run(s): the last gave "
                      f"{achieved:.4g} mm ({error * 100:+.2f} %, tolerance ±{self.tolerance * 100:g} %)")
            self._record(item, attempt, achieved, "missed", reason)
            return reason
        try:
            predicted, slope = local_model(self.params, item.frequency_hz, item.command_pct, self.valves,
                                           self.request.periods)
            nxt = correct(item.command_pct, achieved, target, slope, predicted,
                          runs[-2] if len(runs) >= 2 else None)
        except (ValueError, ArithmeticError) as err:
            reason = f"target {target:g} mm: the command could not be corrected from {achieved:.4g} mm: {err}"
            self._record(item, attempt, achieved, "missed", reason)
            return reason
        if nxt >= 100.0 and achieved < target and math.isclose(item.command_pct, 100.0):
            reason = f"target {target:g} mm needs more than 100 % command on this rig ({achieved:.4g} mm at 100 %)"
            self._record(item, attempt, achieved, "missed", reason)
            return reason
        self._record(item, attempt, achieved, "corrected")
        (pid,) = self.store.add_points(self.sweep_id, [(item.frequency_hz, nxt)], start_index=self._count)
        follow = Item(self._count, item.frequency_hz, nxt, pid, item.target)
        self._count += 1
        self._record(follow, attempt + 1, None, "pending")
        self._pending.insert(0, follow)  # right after: the rig as it is now
        return None

    def failed(self, item: Item, reason: str) -> None:
        """A run of the target failed (the rig, not the target): the target ends there."""
        attempt = len(self._runs[self._t(item)]) + 1
        self._record(item, attempt, None, "failed", reason)
