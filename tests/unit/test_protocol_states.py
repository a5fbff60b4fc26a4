"""The sweep and point states are one table (rig/protocol/states.py, issue 28): the store's CHECK
constraints accept exactly its states, the store refuses every transition the table does not
allow, a restart leaves no sweep in a live state, and the dashboard keeps no list of its own.

Unit tier: SQLite files in tmp_path only; no sockets, subprocesses or sleeps."""

from __future__ import annotations

import json
import re
import sqlite3
from collections import deque
from pathlib import Path

import pytest

from rig.protocol import states
from rig.protocol.states import (
    LIVE_SWEEP_STATES,
    POINT_TRANSITIONS,
    SWEEP_TRANSITIONS,
    TERMINAL_SWEEP_STATES,
    PointState,
    SweepState,
)
from rig.store import Store, StoreError, schema

STATIC = Path(__file__).resolve().parents[2] / "rig" / "dashboard" / "static"
NOW = "2025-01-01T00:00:00+00:00"


def _path_to(table, start, goal) -> list:
    """The states from ``start`` to ``goal`` along the table (breadth first), or [] if unreachable."""
    seen, todo = {start: [start]}, deque([start])
    while todo:
        s = todo.popleft()
        if s == goal:
            return seen[s]
        for n in table[s]:
            if n not in seen:
                seen[n] = seen[s] + [n]
                todo.append(n)
    return []


# ---------------------------------------------------------------- the table itself


@pytest.mark.parametrize("table, enum", [(SWEEP_TRANSITIONS, SweepState), (POINT_TRANSITIONS, PointState)])
def test_the_table_has_a_row_for_every_state_and_names_only_states(table, enum):
    assert list(table) == list(enum)
    for s, nxt in table.items():
        assert all(isinstance(n, enum) for n in nxt), s
        assert s not in nxt and len(set(nxt)) == len(nxt), s


def test_live_and_terminal_split_the_states_and_every_live_state_can_end():
    assert set(LIVE_SWEEP_STATES) | set(TERMINAL_SWEEP_STATES) == set(SweepState)
    assert not set(LIVE_SWEEP_STATES) & set(TERMINAL_SWEEP_STATES)
    assert set(LIVE_SWEEP_STATES) == {"queued", "running", "paused"}
    assert set(TERMINAL_SWEEP_STATES) == {"done", "aborted", "failed", "interrupted"}
    assert states.SWEEP_INITIAL in LIVE_SWEEP_STATES and states.SWEEP_SUCCESS in TERMINAL_SWEEP_STATES
    for s in LIVE_SWEEP_STATES:  # recovery can settle any of them
        assert SweepState.interrupted in SWEEP_TRANSITIONS[s], s
    for s in SweepState:  # every state is reachable from the initial one
        assert _path_to(SWEEP_TRANSITIONS, states.SWEEP_INITIAL, s), s
    for s in PointState:
        assert _path_to(POINT_TRANSITIONS, states.POINT_INITIAL, s), s
    assert set(states.TERMINAL_POINT_STATES) == {"done", "failed", "incomplete"}
    assert set(states.POINT_REASON_REQUIRED) <= set(states.TERMINAL_POINT_STATES)


def test_the_catalogue_is_the_table_as_json():
    cat = json.loads(json.dumps(states.catalogue()))
    for key, table in (("sweep", SWEEP_TRANSITIONS), ("point", POINT_TRANSITIONS)):
        got = cat[key]
        assert got["states"] == [s.value for s in table]
        assert got["transitions"] == {s.value: [n.value for n in nxt] for s, nxt in table.items()}
        assert set(got["live"]) | set(got["terminal"]) == set(got["states"])
        assert all(not got["transitions"][s] for s in got["terminal"])
    assert cat["sweep"]["live"] == ["queued", "running", "paused"] and cat["sweep"]["success"] == "done"
    assert cat["point"]["reason_required"] == ["failed", "incomplete"]


# ---------------------------------------------------------------- the store's CHECK, read from the file


def _check_values(db: Path, table: str) -> set[str]:
    """The values the ``state`` CHECK of ``table`` allows, read from the schema SQLite holds."""
    conn = sqlite3.connect(db)
    try:
        (sql,) = conn.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = ?", (table,)).fetchone()
    finally:
        conn.close()
    m = re.search(r"\bstate\s+TEXT[^,]*?CHECK \(state IN \(([^)]*)\)\)", sql)
    assert m, sql
    return set(re.findall(r"'([^']*)'", m.group(1)))


def test_the_stored_check_constraints_allow_exactly_the_tables_states(tmp_path):
    db = tmp_path / "check.db"
    Store(db).close()
    assert _check_values(db, "sweeps") == set(SWEEP_TRANSITIONS)
    assert _check_values(db, "points") == set(POINT_TRANSITIONS)
    assert schema.SweepState is SweepState and schema.PointState is PointState  # re-exported, not copied
    conn = sqlite3.connect(db)
    try:
        for s in SWEEP_TRANSITIONS:
            conn.execute("INSERT INTO sweeps (label, state, request_json, config_json, software_version,"
                         " plc_identity_json, created_at, updated_at) VALUES ('x', ?, '{}', '{}', 'v', '{}', ?, ?)",
                         (s.value, NOW, NOW))
        with pytest.raises(sqlite3.IntegrityError, match="CHECK"):
            conn.execute("UPDATE sweeps SET state = 'resumed' WHERE id = 1")
    finally:
        conn.close()


# ---------------------------------------------------------------- the store enforces the table


def _sweep_in(store: Store, state: SweepState) -> int:
    sid = store.create_sweep("s", {}, {}, "v", {})
    for nxt in _path_to(SWEEP_TRANSITIONS, states.SWEEP_INITIAL, state)[1:]:
        store.set_sweep_state(sid, nxt, "test" if nxt in TERMINAL_SWEEP_STATES else None)
    assert store.get_sweep(sid)["state"] == state
    return sid


def _point_in(store: Store, sid: int, idx: int, state: PointState) -> int:
    pid = store.add_point(sid, idx, 1.0 + idx, 50.0)
    for nxt in _path_to(POINT_TRANSITIONS, states.POINT_INITIAL, state)[1:]:
        store.set_point_state(pid, nxt, "test")
    return pid


def test_the_store_allows_exactly_the_sweep_transitions_of_the_table(tmp_path):
    with Store(tmp_path / "t.db") as store:
        for a in SweepState:
            for b in SweepState:
                sid = _sweep_in(store, a)
                if b in SWEEP_TRANSITIONS[a]:
                    store.set_sweep_state(sid, b, "test")
                    assert store.get_sweep(sid)["state"] == b
                else:
                    with pytest.raises(StoreError, match=f"sweep {sid} is {a}") as err:
                        store.set_sweep_state(sid, b, "test")
                    assert store.get_sweep(sid)["state"] == a, (a, b)  # nothing changed
                    if a in LIVE_SWEEP_STATES:
                        assert f"cannot become {b}" in str(err.value)


def test_the_store_allows_exactly_the_point_transitions_of_the_table(tmp_path):
    with Store(tmp_path / "p.db") as store:
        sid = store.create_sweep("s", {}, {}, "v", {})
        idx = 0
        for a in PointState:
            for b in PointState:
                pid = _point_in(store, sid, idx, a)
                idx += 1
                if b in POINT_TRANSITIONS[a]:
                    store.set_point_state(pid, b, "test")
                    assert store.get_sweep(sid)["points"][-1]["state"] == b
                else:
                    with pytest.raises(StoreError, match=f"point {pid} is {a} and cannot become {b}"):
                        store.set_point_state(pid, b, "test")
                    assert store.get_sweep(sid)["points"][-1]["state"] == a, (a, b)


# ---------------------------------------------------------------- crash recovery from every live state


@pytest.mark.parametrize("crashed_in", LIVE_SWEEP_STATES)
def test_a_sweep_crashed_in_any_live_state_is_terminal_with_a_reason_after_a_restart(tmp_path, crashed_in):
    db = tmp_path / "crash.db"
    with Store(db) as store:  # the process dies with the sweep in ``crashed_in``
        sid = _sweep_in(store, crashed_in)
        pid = store.add_point(sid, 0, 5.0, 20.0)
        if crashed_in != SweepState.queued:
            store.set_point_state(pid, "running")
    with Store(db) as store:  # the restart
        assert store.mark_interrupted_on_startup() == [sid]
        s = store.get_sweep(sid)
        assert s["state"] in TERMINAL_SWEEP_STATES and s["state"] == "interrupted"
        assert s["reason"] == f"the service stopped while the sweep was {crashed_in}"
        point = s["points"][0]
        if crashed_in == SweepState.queued:
            assert point["state"] == "pending"  # never started: nothing to settle
        else:
            assert point["state"] == "incomplete" and point["reason"].endswith("runs stored: none")
        last = [e["payload"] for e in store.events(sid) if e["kind"] == "sweep_state"][-1]
        assert last == {"state": "interrupted", "previous": crashed_in, "reason": s["reason"]}
        assert store.mark_interrupted_on_startup() == []  # settled for good
        with pytest.raises(StoreError, match="finished sweep cannot change"):
            store.set_sweep_state(sid, "running")


# ---------------------------------------------------------------- the other users read the table


def test_the_views_the_confirmation_and_the_live_query_use_the_live_set(tmp_path):
    from rig.store import model_versions as stored
    from rig.api import views
    from rig.api.confirmation import confirmation

    with Store(tmp_path / "v.db") as store:
        for s in SweepState:
            raw = {"state": s.value, "points": [{"state": "running", "index": 0, "frequency_hz": 5.0,
                                                 "command_pct": 20.0, "runs": []}]}
            shows_current = views.progress_of(raw, 0.001).current is not None
            assert shows_current == (s in LIVE_SWEEP_STATES), s
            if s in LIVE_SWEEP_STATES:  # pending without touching the store or the model
                assert confirmation(store, 1, 1, None, s.value)["state"] == "pending"  # type: ignore[arg-type]
        for s in SweepState:
            sid = _sweep_in(store, s)
            assert stored.live_sweep(store) == (sid if s in LIVE_SWEEP_STATES else None), s
            if s in LIVE_SWEEP_STATES:
                store.set_sweep_state(sid, "failed", "test")


def test_the_dashboard_keeps_no_list_of_states_or_event_kinds():
    from rig.protocol.events import POINT_STATE_OF, ROLES, EventKind, event_roles

    # names that are nothing but a sweep or point state, and every event kind ("estop" is also the
    # e-stop button's id and a PLC fault name, so it is left out)
    own = {"queued", "paused", "aborted", "interrupted", "pending", "incomplete"} | {k.value for k in EventKind}
    own.discard("estop")
    for name in ("app.js", "models.js"):
        text = (STATIC / name).read_text()
        found = sorted(w for w in own if re.search(rf"[\"'`]{w}[\"'`]", text))
        assert not found, f"{name} hard-codes {found}: read them from GET /api/protocol"
    assert "/api/protocol" in (STATIC / "app.js").read_text()
    roles = event_roles()
    assert set(roles["point_state"].values()) <= set(PointState) and set(POINT_STATE_OF) <= set(EventKind)
    assert all(k in EventKind for kinds in ROLES.values() for k in kinds)
