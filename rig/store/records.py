"""The typed records the store's repositories return. They are dicts (JSON as they are, and what
the views, the API and the sweep-folder export have always read), typed key by key."""

from __future__ import annotations

from typing import Any, NamedTuple, NotRequired, TypedDict


class RunInfo(TypedDict):
    """A run without its samples (``Store.get_run_record`` has them)."""

    id: int
    valves: str
    file_name: str
    quantity: str
    unit: str
    sample_rate_hz: float
    trigger_delay_s: float
    n_samples: int
    # not in the lean outline (``Store.sweep_outline``): each costs a walk over the samples' pages
    periods: NotRequired[int]
    has_table: NotRequired[bool]
    created_at: NotRequired[str]


class MetricRecord(TypedDict):
    summary: dict[str, Any]
    curves: NotRequired[dict[str, Any]]  # not without curves (get_sweep(curves=False), the outline)
    updated_at: NotRequired[str]  # not in the outline


class PointRecord(TypedDict):
    id: int
    index: int
    frequency_hz: float
    command_pct: float
    state: str
    reason: str | None
    created_at: str
    updated_at: str
    runs: list[RunInfo]
    metrics: dict[str, MetricRecord]  # by kind: measured, simulated
    target: NotRequired[dict[str, Any] | None]  # with the sweep (a target-amplitude sweep's point)


class SweepRow(TypedDict):
    id: int
    label: str
    state: str
    reason: str | None
    software_version: str
    created_at: str
    started_at: str | None
    finished_at: str | None
    updated_at: str


class SweepSummary(SweepRow):
    """A sweep in the list: its row and its point counts per state."""

    points: dict[str, int]


class SweepRecord(SweepRow):
    """A sweep with its snapshots and its points (index order)."""

    request: dict[str, Any]
    config: dict[str, Any]
    plc_identity: dict[str, Any]
    points: list[PointRecord]


class EventRecord(TypedDict):
    """An entry of a sweep's own record (rig.protocol.events.LogKind)."""

    id: int
    sweep_id: int
    ts: str
    kind: str
    payload: dict[str, Any]


class StreamEvent(NamedTuple):
    """An event of the live log, as the API processes tail it."""

    id: int
    ts: float
    kind: str
    payload: dict[str, Any]
