"""The rig's commissioning records: each `rig commission` report, stored so that later sweeps can
name the commissioning they ran after (docs/commissioning.md).

A record is never changed once written. A sweep stores a reference to the latest record at its start
(in its PLC identity), so an engineer can tell whether the rig it measured had passed its checks.
"""

from __future__ import annotations

import json
from typing import Any

from rig.store.errors import NotFoundError
from rig.store.encoding import utc_now
from rig.store.store import Store

_COLS = "id, plc, started_at, passed, failed_stage, model_version, software_version, created_at"


def _row(r: tuple[Any, ...]) -> dict[str, Any]:
    return {"id": r[0], "plc": r[1], "started_at": r[2], "passed": bool(r[3]), "failed_stage": r[4],
            "model_version": r[5], "software_version": r[6], "created_at": r[7]}


def record_commissioning(store: Store, report: dict[str, Any], software_version: str, model_version: int = 0) -> int:
    """Store a commissioning report (the dict of ``CommissionReport.to_json``); returns its record id."""
    for key in ("plc", "started", "passed", "stages"):
        if key not in report:
            raise ValueError(f"a commissioning report needs {key!r}; this one has {sorted(report)}")
    if not isinstance(model_version, int) or model_version < 0:
        raise ValueError(f"model version {model_version!r} must be a whole number >= 0 (0 is the baseline)")
    failed = next((s["name"] for s in report["stages"] if s.get("passed") is False), None)
    text = json.dumps(report, allow_nan=False)
    with store.db.write("store a commissioning record") as conn:
        cur = conn.execute(
            "INSERT INTO commissioning (plc, started_at, passed, failed_stage, model_version, software_version,"
            " report_json, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (str(report["plc"]), str(report["started"]), int(bool(report["passed"])), failed, model_version,
             software_version, text, utc_now()))
        return int(cur.lastrowid or 0)


def list_commissioning(store: Store) -> list[dict[str, Any]]:
    """Every record, newest first, without the reports."""
    with store.db.read("list commissioning records") as conn:
        return [_row(r) for r in conn.execute(f"SELECT {_COLS} FROM commissioning ORDER BY id DESC")]


def get_commissioning(store: Store, record_id: int) -> dict[str, Any]:
    """One record with its full report."""
    op = f"read commissioning record {record_id}"
    with store.db.read(op) as conn:
        r = conn.execute(f"SELECT {_COLS}, report_json FROM commissioning WHERE id = ?", (int(record_id),)).fetchone()
    if r is None:
        raise NotFoundError(store.path, op, f"there is no commissioning record {record_id}")
    return {**_row(r[:-1]), "report": json.loads(r[-1])}


def latest_commissioning(store: Store) -> dict[str, Any]:
    """What a sweep records at its start: the latest record's id, verdict and date, or that there is none."""
    with store.db.read("read the latest commissioning record") as conn:
        r = conn.execute(f"SELECT {_COLS} FROM commissioning ORDER BY id DESC LIMIT 1").fetchone()
    if r is None:
        return {"id": None, "passed": None, "note": "this rig has no commissioning record in this store (run `rig commission`)"}
    rec = _row(r)
    return {"id": rec["id"], "passed": rec["passed"], "started_at": rec["started_at"], "plc": rec["plc"],
            "failed_stage": rec["failed_stage"], "model_version": rec["model_version"]}
