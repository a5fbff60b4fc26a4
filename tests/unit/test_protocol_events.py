"""The event kinds, their payloads and the states are defined once, in rig/protocol (issue 28):
no other module of rig, and no file of the dashboard, keeps a list of its own.

Unit tier: reads the source files and uses a store in tmp_path; no sockets."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from rig.protocol.events import PAYLOADS, ControlKind, EventKind, LogKind, checked_payload, event_catalogue
from rig.protocol.runs import MetricKind, Valves
from rig.protocol.states import PointState, SweepState
from rig.store import Store

RIG = Path(__file__).resolve().parents[2] / "rig"
PROTOCOL = RIG / "protocol"
VOCABULARY = ({s.value for s in SweepState} | {s.value for s in PointState} | {k.value for k in EventKind}
              | {k.value for k in ControlKind} | {k.value for k in LogKind})
ENUMS = ("SweepState", "PointState", "EventKind", "ControlKind", "LogKind", "Valves", "MetricKind")


def _sources():
    return [p for p in RIG.rglob("*.py") if PROTOCOL not in p.parents]


def test_the_vocabulary_enums_are_defined_in_the_protocol_package_only():
    for p in _sources():
        text = p.read_text()
        for name in ENUMS:
            assert not re.search(rf"^class {name}\b", text, re.M), f"{p.relative_to(RIG)} defines {name} again"
    for p in _sources():  # and no payload model of an event kind
        text = p.read_text()
        for model in PAYLOADS.values():
            assert not re.search(rf"^class {model.__name__}\(", text, re.M), f"{p.relative_to(RIG)}: {model.__name__}"


def _literal_lists(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            yield node.lineno, node.elts
        elif isinstance(node, ast.Dict):
            yield node.lineno, [k for k in node.keys if k is not None]


def _is_list_of_ours(elts) -> bool:
    strings = [e.value for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
    return len(strings) >= 2 and len(strings) == len(elts) and all(v in VOCABULARY for v in strings)


def test_no_module_outside_the_protocol_lists_states_or_event_kinds():
    """A tuple, list, set or dict keys of two or more strings, each a state or event-kind name, is a
    second list. (A progress dict's "done", "failed", "total" or the target outcomes "pending",
    "reached", ... are other vocabularies that share a word.)"""
    found = []
    for p in _sources():
        for line, elts in _literal_lists(ast.parse(p.read_text())):
            if _is_list_of_ours(elts):
                found.append(f"{p.relative_to(RIG)}:{line}: {[e.value for e in elts]}")
    assert not found, "lists of states or event kinds outside rig/protocol: " + "; ".join(found)


def test_the_check_finds_a_list_when_there_is_one():
    tree = ast.parse("LIVE = ('queued', 'running', 'paused')\nX = {'point_done': 1, 'point_failed': 2}\n"
                     "P = {'done': 1, 'failed': 0, 'total': 2}")
    assert [_is_list_of_ours(elts) for _, elts in _literal_lists(tree)] == [True, True, False]


@pytest.mark.parametrize("name", sorted(p.name for p in (RIG / "dashboard" / "static").glob("*.js")))
def test_no_dashboard_script_lists_event_kinds(name):
    text = (RIG / "dashboard" / "static" / name).read_text()
    own = {k.value for k in EventKind} - {"estop"}  # "estop" is also the button's id and a PLC fault name
    found = sorted(w for w in own if re.search(rf"[\"'`]{w}[\"'`]", text))
    assert not found, f"{name} hard-codes {found}: read them from GET /api/protocol"


def test_the_catalogue_and_the_check_are_the_tables():
    cat = event_catalogue()
    assert cat["kinds"] == [k.value for k in EventKind] and list(PAYLOADS) == list(EventKind)
    assert cat["control"] == ["resync", "dropped"]
    kind, payload = checked_payload("run_started", {"sweep_id": 1, "index": 0, "valves": "dual"})
    assert kind is EventKind.run_started and payload == {"sweep_id": 1, "index": 0, "valves": "dual"}
    with pytest.raises(ValueError):
        checked_payload("run_started", {"sweep_id": 1, "index": 0, "valves": "triple"})
    with pytest.raises(ValueError):
        checked_payload("teapot", {})
    assert {v.value for v in Valves} == {"single", "dual"} and {m.value for m in MetricKind} == {"measured", "simulated"}


def test_a_sweeps_own_record_holds_only_log_kinds(tmp_path):
    from rig.vibxpert.record import ExportRecord
    from rig.vibxpert.sweep_folder import SweepRun

    rec = ExportRecord(quantity="displacement", unit="mm", sample_rate_hz=1000.0, values=[0.0, 1.0, 0.5],
                       trigger_delay_s=0.0, metadata={}, source="test")
    with Store(tmp_path / "e.db") as store:
        sid = store.create_sweep("a", {}, {}, "0", {})
        pid = store.add_point(sid, 0, 5.0, 20.0)
        store.set_sweep_state(sid, "running")
        store.set_point_state(pid, "running")
        store.set_point_state(pid, "failed", "test")
        store.log_event(sid, LogKind.diagnosis, {"cause": None})
        imported = store.import_sweep("b", [SweepRun("r1.csv", 5.0, 20.0, "single", None, rec)],
                                      request={}, config={}, software_version="0")
        kinds = {e["kind"] for s in (sid, imported) for e in store.events(s)}
    assert kinds == {k.value for k in LogKind}
