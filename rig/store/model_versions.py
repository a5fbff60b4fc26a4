"""Model versions in the store (schema v3 in rig.store.schema).

A version is a set of parameter values on top of the baseline config. Version 0 is the
baseline itself (no values). Versions are immutable: the schema's triggers refuse any
UPDATE or DELETE of a stored one, so what a sweep was compared against can always be told.
Exactly one version is active: the newest row of ``model_activations``, or version 0 when
there is none. Each sweep row records the version its live simulation ran (``model_id``) and
the version it confirms (``confirms_model_id``), both NULL for sweeps older than schema v3.

These are plain functions over a ``Store`` (its connection and transactions), so a reader
process with ``Store(path, readonly=True)`` can answer every question here. Validation of the
values (``RigParams``) is rig.sweep.model_versions' job; this module stores what it is given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig.protocol.events import LogKind
from rig.protocol.states import LIVE_SWEEP_STATES
from rig.store.encoding import decode_array, dumps, utc_now
from rig.store.errors import NotFoundError, StoreError
from rig.store.store import Store

BASELINE_ID = 0
SOURCES = ("baseline", "diagnosis", "manual", "file")


@dataclass(frozen=True)
class ModelVersion:
    id: int
    label: str
    source: str  # baseline | diagnosis | manual | file
    parameters: dict[str, Any]  # {RigParams field: value} on top of the baseline config
    baseline: dict[str, Any]  # the baseline's values when the version was made ({} for version 0)
    sweep_id: int | None
    diagnosis_event_id: int | None
    created_at: str
    created_by: str
    software_version: str
    activated_at: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id, "label": self.label, "source": self.source, "parameters": self.parameters,
            "provenance": {"sweep_id": self.sweep_id, "diagnosis_event_id": self.diagnosis_event_id,
                           "created_at": self.created_at, "created_by": self.created_by,
                           "software_version": self.software_version},
            "activated_at": self.activated_at,
        }


_COLS = ("id, label, source, parameters_json, baseline_json, sweep_id, diagnosis_event_id, created_at, created_by,"
         " software_version")


def _version(row: tuple[Any, ...], activations: list[str]) -> ModelVersion:
    vid, label, source, p_json, b_json, sweep_id, event_id, created, by, sw = row
    return ModelVersion(vid, label, source, json.loads(p_json), json.loads(b_json), sweep_id, event_id, created, by, sw,
                        activations)


def create_version(store: Store, *, label: str, source: str, parameters: dict[str, Any], baseline: dict[str, Any], created_by: str,
                   software_version: str, sweep_id: int | None = None, diagnosis_event_id: int | None = None) -> int:
    """Store a new version (never active by itself); returns its id."""
    if source not in SOURCES[1:]:
        raise ValueError(f"model version source {source!r} is not one of {', '.join(SOURCES[1:])}")
    p_json, b_json = dumps(parameters, "model parameters"), dumps(baseline, "baseline parameters")
    op = f"create model version {label!r}"
    with store.db.write(op) as conn:
        if sweep_id is not None:
            store.db.one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
        cur = conn.execute(
            f"INSERT INTO model_versions ({_COLS}) VALUES ((SELECT max(id) + 1 FROM model_versions),"
            " ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (str(label), source, p_json, b_json, sweep_id, diagnosis_event_id, utc_now(), str(created_by),
             str(software_version)),
        )
        return int(cur.lastrowid or 0)


def get_version(store: Store, model_id: int) -> ModelVersion:
    op = f"read model version {model_id}"
    with store.db.read(op) as conn:
        row = store.db.one(conn, f"SELECT {_COLS} FROM model_versions WHERE id = ?", (int(model_id),), op,
                         f"model version {model_id} (GET /api/models lists them)")
        acts = [a for (a,) in conn.execute(
            "SELECT activated_at FROM model_activations WHERE model_id = ? ORDER BY id", (int(model_id),))]
    return _version(row, acts)


def list_versions(store: Store) -> list[ModelVersion]:
    """Every version, oldest first."""
    with store.db.read("list model versions") as conn:
        rows = conn.execute(f"SELECT {_COLS} FROM model_versions ORDER BY id").fetchall()
        acts: dict[int, list[str]] = {}
        for mid, at in conn.execute("SELECT model_id, activated_at FROM model_activations ORDER BY id"):
            acts.setdefault(mid, []).append(at)
    return [_version(r, acts.get(r[0], [])) for r in rows]


def active_id(store: Store) -> int:
    """The active version: the latest activation, or the baseline when none was ever made."""
    with store.db.read("read the active model version") as conn:
        row = conn.execute("SELECT model_id FROM model_activations ORDER BY id DESC LIMIT 1").fetchone()
    return BASELINE_ID if row is None else int(row[0])


def activate(store: Store, model_id: int, activated_by: str) -> None:
    """Make ``model_id`` the active version (logged with when and by whom). An unknown id changes nothing."""
    op = f"activate model version {model_id}"
    with store.db.write(op) as conn:
        store.db.one(conn, "SELECT 1 FROM model_versions WHERE id = ?", (int(model_id),), op,
                   f"model version {model_id} (GET /api/models lists them)")
        conn.execute("INSERT INTO model_activations (model_id, activated_at, activated_by) VALUES (?, ?, ?)",
                     (int(model_id), utc_now(), str(activated_by)))


def stamp(store: Store) -> str:
    """Changes whenever a version is made or activated (a cache key for readers)."""
    with store.db.read("read model versions' stamp") as conn:
        row = conn.execute("SELECT (SELECT max(id) FROM model_versions), (SELECT max(id) FROM model_activations)").fetchone()
    return f"{row[0]}|{row[1]}"


def sweep_models(store: Store, sweep_id: int) -> tuple[int | None, int | None]:
    """(model_id, confirms_model_id) of a sweep; (None, None) for a sweep older than model versions."""
    op = f"read the model version of sweep {sweep_id}"
    with store.db.read(op) as conn:
        row = store.db.one(conn, "SELECT model_id, confirms_model_id FROM sweeps WHERE id = ?", (int(sweep_id),), op,
                         f"sweep {sweep_id}")
    return row[0], row[1]


def diagnosis_event(store: Store, event_id: int) -> tuple[int, dict[str, Any]] | None:
    """(sweep id, diagnosis) of the diagnosis stored as event ``event_id``, or None."""
    with store.db.read(f"read diagnosis {event_id}") as conn:
        row = conn.execute("SELECT sweep_id, payload_json FROM events WHERE id = ? AND kind = ?",
                           (int(event_id), LogKind.diagnosis)).fetchone()
    return None if row is None else (int(row[0]), json.loads(row[1]))


def live_sweep(store: Store) -> int | None:
    """The sweep the store shows in a live state (queued, running, paused: the rig's CPU is busy
    with it), or None."""
    with store.db.read("read the live sweep") as conn:
        row = conn.execute(f"SELECT id FROM sweeps WHERE state IN ({', '.join('?' * len(LIVE_SWEEP_STATES))})"
                           " ORDER BY id DESC LIMIT 1", LIVE_SWEEP_STATES).fetchone()
    return None if row is None else int(row[0])


def run_tables(store: Store, sweep_id: int) -> dict[tuple[int, str], np.ndarray]:
    """{(point index, valves): the INT command table that was sent} for the runs that stored one."""
    op = f"read the command tables of sweep {sweep_id}"
    with store.db.read(op) as conn:
        store.db.one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (int(sweep_id),), op, f"sweep {sweep_id}")
        rows = conn.execute(
            "SELECT p.idx, r.valves, r.table_counts FROM runs r JOIN points p ON p.id = r.point_id"
            " WHERE p.sweep_id = ? AND r.table_counts IS NOT NULL", (int(sweep_id),)).fetchall()
    out = {}
    for idx, valves, blob in rows:
        try:
            out[(idx, valves)] = decode_array(blob)
        except Exception as err:  # noqa: BLE001 - zlib/npy errors: name the run
            raise StoreError(store.path, op, f"the stored command table of point {idx} ({valves}) is damaged ({err})") from None
    return out


__all__ = ["BASELINE_ID", "ModelVersion", "NotFoundError", "activate", "active_id", "create_version", "diagnosis_event", "get_version",
           "list_versions", "live_sweep", "run_tables", "stamp", "sweep_models"]
