"""The events the stream carries: their kinds, the payload of each, and what a kind means to a
client that shows sweeps; one table each.

Every event is published through ``rig.sweep.events.EventBus.publish`` (or the rig process's
``StoreEventLog``), which checks its payload against the model of its kind (``checked_payload``),
so what the stream carries is what ``GET /api/events/kinds`` documents (``event_catalogue``).
The dashboard subscribes to the kinds ``GET /api/protocol`` lists and reads what each means from
``event_roles``, not from lists of its own. ``LogKind`` names the entries of a sweep's own record
(the store's ``events`` table), which the stream does not carry.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict

from rig.protocol.runs import Valves
from rig.protocol.states import PointState, SweepState

QUEUE_LIMIT = 1000  # events a listener may have unread before it is dropped (a ``dropped`` event says so)


class EventKind(StrEnum):
    sweep_created = "sweep_created"
    sweep_state = "sweep_state"
    point_started = "point_started"
    run_started = "run_started"
    run_done = "run_done"
    point_done = "point_done"
    point_failed = "point_failed"
    estop = "estop"
    presence_lost = "presence_lost"
    pause_requested = "pause_requested"
    resume_requested = "resume_requested"
    abort_requested = "abort_requested"
    diagnosis_done = "diagnosis_done"


class ControlKind(StrEnum):
    """Sent by the stream itself, to one listener, without an id."""

    resync = "resync"
    dropped = "dropped"


class _Payload(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SweepCreated(_Payload):
    sweep_id: int
    total: int
    label: str


class SweepStateChanged(_Payload):
    sweep_id: int
    state: SweepState
    reason: str | None
    recorded: bool = True  # False: the store refused to record it (disk full, read-only)


class PointStarted(_Payload):
    sweep_id: int
    index: int
    frequency_hz: float
    command_pct: float


class RunStarted(_Payload):
    sweep_id: int
    index: int
    valves: Valves


class RunDone(RunStarted):
    run_id: int
    file: str


class PointDone(PointStarted):
    measured: dict[str, Any]
    simulated: dict[str, Any]
    simulation_lead_s: float
    progress: dict[str, Any] | None


class PointFailed(PointStarted):
    reason: str


class Estop(_Payload):
    sweep_id: int | None


class PresenceLost(_Payload):
    """An attended sweep's operator was not heard within the bound: the rig e-stops (rig.sweep.presence)."""

    sweep_id: int
    reason: str


class SweepRequestDone(_Payload):
    sweep_id: int


class AbortRequested(SweepRequestDone):
    reason: str


class DiagnosisDone(_Payload):
    sweep_id: int
    cause: str | None
    error: str | None = None


PAYLOADS: Mapping[EventKind, type[_Payload]] = {
    EventKind.sweep_created: SweepCreated,
    EventKind.sweep_state: SweepStateChanged,
    EventKind.point_started: PointStarted,
    EventKind.run_started: RunStarted,
    EventKind.run_done: RunDone,
    EventKind.point_done: PointDone,
    EventKind.point_failed: PointFailed,
    EventKind.estop: Estop,
    EventKind.presence_lost: PresenceLost,
    EventKind.pause_requested: SweepRequestDone,
    EventKind.resume_requested: SweepRequestDone,
    EventKind.abort_requested: AbortRequested,
    EventKind.diagnosis_done: DiagnosisDone,
}


# What a kind means to a client that shows sweeps; the dashboard reads these (GET /api/protocol)
# instead of kind names of its own: the point state a point event announces, the kind that
# names a run being measured, the kind that makes a new sweep, the kinds after which the sweep
# list and the rig's state are read again.
POINT_STATE_OF: Mapping[EventKind, PointState] = {
    EventKind.point_started: PointState.running,
    EventKind.point_done: PointState.done,
    EventKind.point_failed: PointState.failed,
}
ROLES: Mapping[str, tuple[EventKind, ...]] = {
    "run_started": (EventKind.run_started,),
    "new_sweep": (EventKind.sweep_created,),
    "sweep_list": (EventKind.sweep_state, EventKind.estop),
}


def event_roles() -> dict[str, object]:
    """``POINT_STATE_OF`` and ``ROLES`` as JSON."""
    return {"point_state": {k.value: v.value for k, v in POINT_STATE_OF.items()},
            **{role: [k.value for k in kinds] for role, kinds in ROLES.items()}}


def event_catalogue() -> dict[str, object]:
    """Every kind the stream sends, with the JSON schema of its data (for ``/api/events/kinds``)."""
    return {
        "kinds": [k.value for k in EventKind],
        "control": [k.value for k in ControlKind],
        "payloads": {k.value: PAYLOADS[k].model_json_schema() for k in EventKind},
        "queue_limit": QUEUE_LIMIT,
    }


class LogKind(StrEnum):
    """The entries of a sweep's own record (``Store.events``), kept for good with the sweep."""

    sweep_state = "sweep_state"  # {state, previous, reason}
    point_state = "point_state"  # {point_id, index, state, previous, reason}
    imported = "imported"  # {runs, points}: the sweep came from a sweep folder
    diagnosis = "diagnosis"  # a diagnosis result (rig.diagnose's to_dict())


def checked_payload(kind: str, data: dict[str, Any]) -> tuple[EventKind, dict[str, Any]]:
    """The kind and its payload as the stream carries it; refuses an unknown kind (ValueError)
    and a payload its kind's model does not accept (pydantic's ValidationError)."""
    k = EventKind(kind)
    return k, PAYLOADS[k].model_validate(data).model_dump(mode="json")
