"""What a run and its metrics are called: the valve modes of a point's two runs and the two kinds
of metrics stored for a point. The store's ``CHECK`` constraints (rig.store.schema)
and the event payloads (rig.protocol.events) are built from these."""

from __future__ import annotations

from enum import StrEnum


class Valves(StrEnum):
    single = "single"
    dual = "dual"


class MetricKind(StrEnum):
    measured = "measured"
    simulated = "simulated"


VALVES: tuple[str, ...] = tuple(v.value for v in Valves)
METRIC_KINDS: tuple[str, ...] = tuple(k.value for k in MetricKind)
