"""The sweep and point states, and the transitions between them: one table each.

``SWEEP_TRANSITIONS[s]`` lists the states a sweep in ``s`` may move to; a state with none is
terminal (the sweep or point is finished for good), every other state is live. Every other
set of states in the code is derived from these tables, so they cannot disagree:

- the store's ``CHECK`` constraints (rig.store.schema, from the enums),
- the store's refusal of a transition the table does not allow (``Store.set_sweep_state``,
  ``Store.set_point_state``),
- crash recovery: after a restart every sweep in a live state is ``interrupted``
  (``Store.mark_interrupted_on_startup``),
- the views' and the confirmations' "still running" test, the live-sweep query,
- the dashboard, which reads ``catalogue()`` from ``GET /api/protocol``.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum


class SweepState(StrEnum):
    queued = "queued"
    running = "running"
    paused = "paused"
    done = "done"
    aborted = "aborted"
    interrupted = "interrupted"
    failed = "failed"


class PointState(StrEnum):
    pending = "pending"
    running = "running"
    done = "done"
    failed = "failed"
    incomplete = "incomplete"


_S, _P = SweepState, PointState

# A sweep is created queued; the runner starts it once the model's process is up.
# queued -> failed: the model's process did not start; -> interrupted: the service stopped (any live state).
SWEEP_TRANSITIONS: Mapping[SweepState, tuple[SweepState, ...]] = {
    _S.queued: (_S.running, _S.aborted, _S.failed, _S.interrupted),
    _S.running: (_S.paused, _S.done, _S.aborted, _S.failed, _S.interrupted),
    _S.paused: (_S.running, _S.aborted, _S.failed, _S.interrupted),
    _S.done: (),
    _S.aborted: (),
    _S.interrupted: (),
    _S.failed: (),
}

# A point is created pending. pending -> failed: the rig was not ready (e-stop, fault) or the sweep
# was aborted before its first run; -> incomplete: the service stopped mid-point (pending: as it
# was about to start, the runner's check of the rig failing under the stop's safe stop).
POINT_TRANSITIONS: Mapping[PointState, tuple[PointState, ...]] = {
    _P.pending: (_P.running, _P.failed, _P.incomplete),
    _P.running: (_P.done, _P.failed, _P.incomplete),
    _P.done: (),
    _P.failed: (),
    _P.incomplete: (),
}

SWEEP_INITIAL = SweepState.queued
POINT_INITIAL = PointState.pending

# Derived from the tables.
SWEEP_STATES: tuple[str, ...] = tuple(s.value for s in SweepState)
POINT_STATES: tuple[str, ...] = tuple(s.value for s in PointState)
TERMINAL_SWEEP_STATES: tuple[SweepState, ...] = tuple(s for s, nxt in SWEEP_TRANSITIONS.items() if not nxt)
LIVE_SWEEP_STATES: tuple[SweepState, ...] = tuple(s for s, nxt in SWEEP_TRANSITIONS.items() if nxt)
TERMINAL_POINT_STATES: tuple[PointState, ...] = tuple(s for s, nxt in POINT_TRANSITIONS.items() if not nxt)
OPEN_POINT_STATES: tuple[PointState, ...] = tuple(s for s, nxt in POINT_TRANSITIONS.items() if nxt)

# The one terminal state of each that is a success (the dashboard shows the others as bad).
SWEEP_SUCCESS = SweepState.done
POINT_SUCCESS = PointState.done
# A point entering one of these must say why.
POINT_REASON_REQUIRED: tuple[PointState, ...] = (PointState.failed, PointState.incomplete)


def sweep_may_go(previous: str, state: str) -> bool:
    """True if the table lets a sweep in ``previous`` move to ``state``."""
    return previous in SWEEP_STATES and state in SWEEP_TRANSITIONS[SweepState(previous)]


def point_may_go(previous: str, state: str) -> bool:
    """True if the table lets a point in ``previous`` move to ``state``."""
    return previous in POINT_STATES and state in POINT_TRANSITIONS[PointState(previous)]


def _table(transitions: Mapping[SweepState, tuple[SweepState, ...]] | Mapping[PointState, tuple[PointState, ...]],
           initial: StrEnum, success: StrEnum) -> dict[str, object]:
    return {
        "states": [s.value for s in transitions],
        "initial": initial.value,
        "transitions": {s.value: [n.value for n in nxt] for s, nxt in transitions.items()},
        "live": [s.value for s, nxt in transitions.items() if nxt],
        "terminal": [s.value for s, nxt in transitions.items() if not nxt],
        "success": success.value,
    }


def catalogue() -> dict[str, object]:
    """The tables as JSON (``GET /api/protocol``): for each of ``sweep`` and ``point`` the states,
    the initial one, the transitions, the live and terminal sets and the successful end."""
    point = _table(POINT_TRANSITIONS, POINT_INITIAL, POINT_SUCCESS)
    point["reason_required"] = [s.value for s in POINT_REASON_REQUIRED]
    return {"sweep": _table(SWEEP_TRANSITIONS, SWEEP_INITIAL, SWEEP_SUCCESS), "point": point}
