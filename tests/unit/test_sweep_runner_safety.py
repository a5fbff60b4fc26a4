"""The sweep runner's safety paths against a scripted driver, in milliseconds (issue 17).

Every way a point can end early: a rig error (either policy, recovery that fails), a store
failure, an unexpected exception, an abort and an e-stop mid-run, a pause. Each asserts that the
outputs were put to 0 (``safe_stop``/``estop``) *before* the failure was recorded, what the point
and the sweep are marked, and what was never started. The driver, store, inbox and simulator are
fakes that log every call into one list, so the order can be checked; the measurement maths
(``run_harmonics``, ``point_metrics``) is replaced, it is tested elsewhere. These are what
``make mutate`` runs against rig/sweep/runner.py (the stack tests in test_faults.py cover the same
paths end to end, at minutes per mutant).
"""

from __future__ import annotations

import threading
from concurrent.futures import Future
from pathlib import Path

import pytest

from rig.errors import RigError
from rig.model import load_params
from rig.store.errors import StoreError
from rig.sweep import runner as runner_mod
from rig.sweep.events import EventBus
from rig.sweep.inbox import Arrival
from rig.protocol.request import SweepRequest
from rig.sweep.runner import RunnerSettings, SweepConflict, SweepRunner

pytestmark = pytest.mark.timeout(60)
BOUND_S = 10.0  # generous: a condition, never a speed


class RigFailure(RigError):
    pass


class Calls(list):
    def names(self) -> list[str]:
        return [c[0] for c in self]

    def index_of(self, name: str, *args) -> int:
        for i, c in enumerate(self):
            if c[0] == name and c[1:1 + len(args)] == args:
                return i
        raise AssertionError(f"{name}{args} was never called: {self}")


class FakeStore:
    def __init__(self, calls: Calls, fail: dict[str, Exception] | None = None):
        self.calls, self.fail = calls, fail or {}
        self.point_states: dict[int, list[tuple[str, str | None]]] = {}
        self.sweep_states: list[tuple[str, str | None]] = []
        self.runs: list[tuple[int, str]] = []

    def _maybe_fail(self, name: str, *args) -> None:
        self.calls.append((f"store.{name}", *args))
        err = self.fail.get(name)
        if err is not None and (not isinstance(err, tuple) or err[0](*args)):
            raise err[1] if isinstance(err, tuple) else err

    def create_sweep(self, label, request, config, version, identity, model_id=None, confirms_model_id=None):
        self._maybe_fail("create_sweep")
        self.created = (label, request, config, version, identity)
        return 7

    def latest_commissioning(self):
        return {"id": None, "passed": None, "note": "no record in this fake store"}

    def add_points(self, sweep_id, points):
        self.points_of = (sweep_id, list(points))
        return [100 + i for i in range(len(points))]

    def set_point_state(self, pid, state, reason=None):
        self._maybe_fail("set_point_state", pid, state)
        self.point_states.setdefault(pid, []).append((state, reason))
        hook = getattr(self, "on_point_state", None)
        if hook is not None:
            hook(pid, state)

    def set_sweep_state(self, sid, state, reason=None):
        self._maybe_fail("set_sweep_state", state)
        assert sid == 7, sid
        self.sweep_states.append((state, reason))

    def add_run(self, pid, valves, record, name, counts, periods):
        self._maybe_fail("add_run", pid, valves)
        self.runs.append((pid, valves))

    def set_metrics(self, pid, kind, summary, curves):
        self._maybe_fail("set_metrics", pid, kind)

    def log_event(self, sid, kind, payload):
        self.calls.append(("store.log_event", kind))

    def final(self, pid):
        return self.point_states[pid][-1]


class FakeDriver:
    """``script[(point_index, valves)]`` is raised by run(); "block" waits for ``cancelled``."""

    def __init__(self, calls: Calls, script=None, recover_error: Exception | None = None):
        self.calls, self.script = calls, dict(script or {})
        self.recover_error = recover_error
        self.point = -1
        self.in_run = threading.Event()
        self.run_id = 0

    def identity(self):
        return {"module": "fake"}

    def prepare(self, counts):
        self.prepared = getattr(self, "prepared", []) + [counts.copy()]
        self.point += 1
        self.calls.append(("driver.prepare", self.point))
        err = self.script.get((self.point, "prepare"))
        if err is not None:
            raise err

    def run(self, valves, n, timeout_s, cancelled):
        self.calls.append(("driver.run", self.point, valves))
        assert n > 0 and timeout_s > n * 1e-3
        what = self.script.get((self.point, valves))
        if what == "block" or what == "block-return":
            self.in_run.set()
            assert cancelled.wait(BOUND_S), "the runner never cancelled the run"
            if what == "block":
                raise RigFailure("the run was stopped")
        elif what is not None:
            raise what
        self.run_id += 1
        return self.run_id

    def safe_stop(self, reason):
        self.calls.append(("driver.safe_stop", reason))

    estop_error: Exception | None = None

    def estop(self):
        self.calls.append(("driver.estop",))
        if self.estop_error is not None:
            raise self.estop_error

    def recover(self, timeout_s):
        self.calls.append(("driver.recover", timeout_s))
        if self.recover_error is not None:
            raise self.recover_error
        return ""

    not_ready: Exception | None = None  # what check_ready() raises (an e-stop, a fault, no link)

    def check_ready(self):
        if self.not_ready is not None:
            raise self.not_ready


class FakeInbox:
    def __init__(self, calls: Calls):
        self.calls = calls

    def wait_for(self, run_id, timeout_s, cancelled=None, on_wait=None):
        self.calls.append(("inbox.wait_for", run_id, timeout_s))
        return Arrival(Path(f"run_{run_id:06d}.txt"), None)


class FakeSimulator:
    def __init__(self, calls: Calls):
        self.calls = calls

    def ready_future(self):
        self.calls.append(("sim.ready_future",))
        fut: Future = Future()
        fut.set_result(True)
        return fut

    def submit(self, counts, n, f, periods, params=None):
        fut: Future = Future()
        fut.set_result({"summary": {"gain_s": 1.0}, "curves": {}})
        return fut


class _Metrics:
    def summary(self):
        return {"gain_s": 1.0}

    def curves(self):
        return {}


@pytest.fixture(autouse=True)
def no_measurement_maths(monkeypatch):
    monkeypatch.setattr(runner_mod, "run_harmonics", lambda run, period: ("harmonics", run.valves))
    monkeypatch.setattr(runner_mod, "point_metrics", lambda single, dual: _Metrics())


def make(script=None, settings=None, store_fail=None, recover_error=None):
    calls = Calls()
    store = FakeStore(calls, store_fail)
    driver = FakeDriver(calls, script, recover_error)
    bus = EventBus()
    runner = SweepRunner(store, driver, FakeInbox(calls), FakeSimulator(calls), bus, load_params(),
                         settings or RunnerSettings(recover_timeout_s=3.5, export_timeout_s=4.5))
    return runner, store, driver, calls, bus


REQUEST = SweepRequest(frequencies_hz=[50.0, 40.0, 30.0], commands_pct=[60.0], periods=8, unattended=True)
P0, P1, P2 = 100, 101, 102


def run_to_end(runner, request=REQUEST):
    sid = runner.start(request, {}, "test")
    assert runner.wait_ended(BOUND_S), "the sweep did not end"
    return sid


def kinds(bus):
    return [e.kind for e in bus.since(0)]


def test_a_clean_sweep_measures_every_point_single_then_dual():
    runner, store, driver, calls, bus = make()
    sid = run_to_end(runner)
    assert sid == 7 and store.sweep_states == [("running", None), ("done", None)]
    assert store.runs == [(p, v) for p in (P0, P1, P2) for v in ("single", "dual")]
    assert all(store.final(p) == ("done", None) for p in (P0, P1, P2))
    assert "driver.safe_stop" not in calls.names() and "driver.recover" not in calls.names()
    assert calls[:2] == [("store.create_sweep",), ("sim.ready_future",)]
    assert calls.index_of("driver.prepare", 0) < calls.index_of("driver.run", 0, "single") < calls.index_of(
        "driver.run", 0, "dual")
    assert ("inbox.wait_for", 1, 4.5) in calls  # the export timeout of the settings
    assert kinds(bus).count("point_done") == 3 and kinds(bus)[-1] == "sweep_state"
    assert runner.active_id is None and runner.progress(sid) is not None
    assert runner.progress(sid)["done"] == 3 and runner.progress(sid)["failed"] == 0
    assert runner.progress(sid)["current"] is None


def test_a_rig_error_zeroes_the_outputs_first_then_marks_the_point_and_the_sweep_goes_on():
    runner, store, driver, calls, bus = make({(1, "dual"): RigFailure("valve jammed")})
    run_to_end(runner)
    stop = calls.index_of("driver.safe_stop", "point 1 failed")
    assert stop < calls.index_of("store.set_point_state", P1, "failed")
    assert store.final(P1) == ("failed", "RigFailure: valve jammed")
    assert calls.index_of("store.set_point_state", P1, "failed") < calls.index_of("driver.recover", 3.5)
    assert calls.index_of("driver.recover", 3.5) < calls.index_of("driver.prepare", 2)
    assert store.final(P0) == ("done", None) and store.final(P2) == ("done", None)
    assert store.sweep_states[-1] == ("done", "1 point(s) failed")
    failed = [e.data for e in bus.since(0) if e.kind == "point_failed"]
    assert failed == [{"sweep_id": 7, "index": 1, "frequency_hz": 40.0, "command_pct": 60.0,
                       "reason": "RigFailure: valve jammed"}]
    assert runner.progress(7)["done"] == 2 and runner.progress(7)["failed"] == 1


def test_with_the_stop_policy_a_rig_error_ends_the_sweep_and_no_later_point_starts():
    settings = RunnerSettings(on_point_failure="stop")
    runner, store, driver, calls, bus = make({(0, "single"): RigFailure("no export")}, settings)
    run_to_end(runner)
    assert calls.index_of("driver.safe_stop", "point 0 failed") < calls.index_of("store.set_point_state", P0, "failed")
    assert store.sweep_states[-1] == ("failed", "point 0 (50 Hz, 60 %) failed: RigFailure: no export")
    assert "driver.recover" not in calls.names() and ("driver.prepare", 1) not in calls
    assert P1 not in store.point_states and P2 not in store.point_states


def test_a_rig_that_does_not_recover_fails_the_sweep_with_both_reasons():
    runner, store, driver, calls, _ = make({(0, "single"): RigFailure("link cut")},
                                           recover_error=RigFailure("PLC not reachable within 3.5 s"))
    run_to_end(runner)
    assert store.sweep_states[-1] == (
        "failed", "point 0 failed (RigFailure: link cut) and the rig did not recover: PLC not reachable within 3.5 s")
    assert ("driver.prepare", 1) not in calls and calls.names().count("driver.safe_stop") == 1


@pytest.mark.parametrize("policy", ["continue", "stop"])
def test_a_store_failure_zeroes_the_outputs_and_stops_whatever_the_policy(policy):
    full = StoreError("/x/rig.db", "add run", "the disk is full", "SQLITE_FULL")
    runner, store, driver, calls, bus = make(settings=RunnerSettings(on_point_failure=policy),
                                             store_fail={"add_run": (lambda pid, v: pid == P1, full)})
    run_to_end(runner)
    assert calls.index_of("driver.safe_stop", "point 1: the store failed") < calls.index_of(
        "store.set_point_state", P1, "failed")
    state, reason = store.final(P1)
    assert state == "failed" and reason.startswith("the store failed, so the sweep stopped: ") and "disk is full" in reason
    assert store.sweep_states[-1][0] == "failed"
    assert store.sweep_states[-1][1] == f"point 1 (40 Hz, 60 %): {reason}"
    assert "driver.recover" not in calls.names() and ("driver.prepare", 2) not in calls
    assert [e.data["reason"] for e in bus.since(0) if e.kind == "point_failed"] == [reason]
    assert runner.progress(7)["failed"] == 1


def test_a_store_that_refuses_even_the_failure_still_ends_the_sweep_as_failed():
    full = StoreError("/x/rig.db", "write", "the disk is full", "SQLITE_FULL")
    runner, store, driver, calls, bus = make(store_fail={
        "add_run": full, "set_point_state": (lambda pid, s: s == "failed", full),
        "set_sweep_state": (lambda s: s == "failed", full)})
    run_to_end(runner)
    assert "driver.safe_stop" in calls.names() and ("driver.prepare", 1) not in calls
    state, reason = runner.unrecorded[7]
    assert state == "failed" and "(not recorded in the store: " in reason and "disk is full" in reason
    last = bus.since(0)[-1]
    assert last.kind == "sweep_state" and last.data["state"] == "failed" and last.data["recorded"] is False


def test_an_unexpected_exception_zeroes_the_outputs_and_fails_the_point_and_the_sweep():
    runner, store, driver, calls, _ = make({(1, "prepare"): ZeroDivisionError("bug")})
    run_to_end(runner)
    assert calls.index_of("driver.safe_stop", "unexpected error") < calls.index_of("store.set_point_state", P1, "failed")
    assert store.final(P1) == ("failed", "unexpected error: ZeroDivisionError: bug")
    assert store.sweep_states[-1] == ("failed", "unexpected error: ZeroDivisionError: bug")
    assert store.final(P0) == ("done", None) and P2 not in store.point_states
    assert runner.progress(7)["current"] is None


def test_an_unexpected_exception_after_a_point_leaves_the_finished_points_alone():
    runner, store, driver, calls, _ = make(store_fail={"set_sweep_state": (lambda s: s == "done", KeyError("x"))})
    run_to_end(runner)
    assert all(store.final(p) == ("done", None) for p in (P0, P1, P2))  # no finished point is marked failed
    assert set(store.point_states) == {P0, P1, P2}  # nor anything that is not a point
    assert ("driver.safe_stop", "unexpected error") in calls
    assert store.sweep_states[-1] == ("failed", "unexpected error: KeyError: 'x'") and runner.unrecorded == {}


@pytest.mark.parametrize("how", ["block", "block-return"])
def test_an_abort_mid_run_stops_the_rig_at_once_and_keeps_the_sweep_as_aborted(how):
    runner, store, driver, calls, bus = make({(1, "single"): how})
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    assert runner.active_id == sid
    runner.abort(sid, "operator says stop")
    # the safe stop came from abort() itself, before the worker saw the cancellation
    assert ("driver.safe_stop", "operator says stop") in calls
    assert runner.wait_ended(BOUND_S)
    assert store.final(P1) == ("failed", "not finished: operator says stop")
    assert store.sweep_states[-1] == ("aborted", "operator says stop")
    assert ("driver.run", 1, "dual") not in calls and ("driver.prepare", 2) not in calls
    assert store.final(P0) == ("done", None) and P2 not in store.point_states
    assert "driver.recover" not in calls.names()
    assert [e.data for e in bus.since(0) if e.kind == "abort_requested"] == [{"sweep_id": sid, "reason": "operator says stop"}]
    with pytest.raises(SweepConflict, match="not running"):
        runner.abort(sid)


def test_an_estop_mid_run_zeroes_the_outputs_first_and_ends_the_sweep_as_aborted():
    runner, store, driver, calls, bus = make({(0, "dual"): "block"})
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    assert runner.estop() == sid
    assert calls.index_of("driver.estop") < len(calls)
    assert runner.wait_ended(BOUND_S)
    assert calls.index_of("driver.estop") < calls.index_of("store.set_point_state", P0, "failed")
    assert store.final(P0) == ("failed", "not finished: e-stop")
    assert store.sweep_states[-1] == ("aborted", "e-stop")
    assert ("driver.prepare", 1) not in calls
    assert [e.data for e in bus.since(0) if e.kind == "estop"] == [{"sweep_id": sid}]


def test_an_estop_the_plc_did_not_take_still_ends_the_sweep():
    # both links busy: the client raises (and stops the heartbeat); the sweep must not go on
    runner, store, driver, calls, bus = make({(0, "dual"): "block"})
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    driver.estop_error = RigFailure("e-stop could not be delivered (safety: busy; main: busy)")
    with pytest.raises(RigFailure):
        runner.estop_now()
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("aborted", "e-stop")
    assert ("driver.prepare", 1) not in calls
    assert sid == 7


def test_an_estop_without_a_sweep_still_reaches_the_rig():
    runner, store, driver, calls, bus = make()
    assert runner.estop() is None
    assert calls == [("driver.estop",)] and [e.data for e in bus.since(0)] == [{"sweep_id": None}]


def test_a_pause_holds_at_the_next_point_boundary_and_an_abort_while_paused_ends_it():
    gate = threading.Event()
    runner, store, driver, calls, bus = make()
    original = driver.run

    def run(valves, n, timeout_s, cancelled):
        rid = original(valves, n, timeout_s, cancelled)
        if driver.point == 0 and valves == "dual":
            driver.in_run.set()
            assert gate.wait(BOUND_S)
        return rid

    driver.run = run
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    runner.pause(sid)
    gate.set()
    deadline = threading.Event()
    for _ in range(1000):
        if ("paused", None) in store.sweep_states:
            break
        deadline.wait(0.01)
    assert ("paused", None) in store.sweep_states and store.final(P0) == ("done", None)
    assert ("driver.prepare", 1) not in calls  # held at the boundary
    assert runner.progress(sid) is not None and runner.active_id == sid
    with pytest.raises(SweepConflict, match="still paused"):
        runner.start(REQUEST, {}, "test")
    runner.abort(sid, "enough")
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("aborted", "enough") and ("driver.prepare", 1) not in calls
    assert ("driver.safe_stop", "enough") in calls


def test_a_paused_sweep_resumes_and_finishes():
    gate = threading.Event()
    runner, store, driver, calls, _ = make()
    original = driver.run

    def run(valves, n, timeout_s, cancelled):
        rid = original(valves, n, timeout_s, cancelled)
        if driver.point == 0 and valves == "dual":
            driver.in_run.set()
            assert gate.wait(BOUND_S)
        return rid

    driver.run = run
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    runner.pause(sid)
    gate.set()
    for _ in range(1000):
        if ("paused", None) in store.sweep_states:
            break
        threading.Event().wait(0.01)
    runner.resume(sid)
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states == [("running", None), ("paused", None), ("running", None), ("done", None)]
    assert "driver.safe_stop" not in calls.names()


def test_a_second_sweep_is_refused_while_one_runs_and_while_an_aborted_one_ends():
    gate = threading.Event()
    runner, store, driver, calls, _ = make()
    original = driver.run

    def run(valves, n, timeout_s, cancelled):  # a driver slow to notice the abort
        driver.in_run.set()
        assert gate.wait(BOUND_S)
        return original(valves, n, timeout_s, cancelled)

    driver.run = run
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    with pytest.raises(SweepConflict, match="sweep 7 is still running; abort it or wait"):
        runner.start(REQUEST, {}, "test")
    runner.abort(sid, "x")
    with pytest.raises(SweepConflict, match=r"sweep 7 is ending \(abort requested \d+\.\d s ago; its outputs are at 0 V\)") as exc:
        runner.start(REQUEST, {}, "test")
    ago = float(str(exc.value).split("requested ")[1].split(" s ago")[0])
    assert 0.0 <= ago < BOUND_S  # seconds since the abort, not since the clock's epoch
    gate.set()
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("aborted", "x") and store.final(P0) == ("failed", "not finished: x")
    with pytest.raises(SweepConflict, match="sweep 7 is not running"):
        runner.pause(sid)
    with pytest.raises(SweepConflict, match="not running"):
        runner.resume(sid)


def test_start_records_the_request_the_config_and_the_rig_identity():
    runner, store, driver, calls, bus = make()
    request = SweepRequest(frequencies_hz=[50.0, 40.0], commands_pct=[60.0, 80.0], periods=8, label="first light", unattended=True)
    sid = runner.start(request, {"model": "baseline"}, "1.2.3")
    thread = runner._thread
    assert thread is not None and thread.name == "sweep-7" and thread.daemon  # never outlives the service
    assert runner.wait_ended(BOUND_S)
    assert store.created == ("first light", request.model_dump(), {"model": "baseline"}, "1.2.3",
                             {"module": "fake", "commissioning": {"id": None, "passed": None, "note": "no record in this fake store"}})
    assert store.points_of == (7, [(50.0, 60.0), (50.0, 80.0), (40.0, 60.0), (40.0, 80.0)])
    assert runner.progress(sid)["total"] == 4 and runner.progress(sid)["done"] == 4
    created = [e.data for e in bus.since(0) if e.kind == "sweep_created"]
    assert created == [{"sweep_id": 7, "total": 4, "label": "first light"}]


def test_an_abort_between_two_points_is_honoured_at_the_boundary_with_its_reason():
    runner, store, driver, calls, bus = make()
    sid_box = []

    def abort_after_first_point(pid, state):
        if pid == P0 and state == "done":
            runner.abort(sid_box[0], "between points")

    store.on_point_state = abort_after_first_point
    sid_box.append(runner.start(REQUEST, {}, "test"))
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("aborted", "between points")
    assert store.final(P0) == ("done", None) and P1 not in store.point_states and ("driver.prepare", 1) not in calls


def test_an_abort_without_a_reason_says_the_operator_did_it():
    runner, store, driver, calls, _ = make({(0, "single"): "block"})
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    runner.abort(sid)
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("aborted", "aborted by the operator")
    assert ("driver.safe_stop", "aborted by the operator") in calls


def test_a_resumed_sweep_is_reported_running_again_not_paused():
    gate, pause_asked = threading.Event(), threading.Event()
    runner, store, driver, calls, _ = make()
    original = driver.run

    def run(valves, n, timeout_s, cancelled):
        rid = original(valves, n, timeout_s, cancelled)
        if driver.point == 0 and valves == "single":
            assert pause_asked.wait(BOUND_S)  # the pause is asked for while point 0 is measured
        if driver.point == 1 and valves == "single":
            driver.in_run.set()
            assert gate.wait(BOUND_S)
        return rid

    driver.run = run
    sid = runner.start(REQUEST, {}, "test")
    runner.pause(sid)  # before the boundary after point 0, which the worker cannot pass before this
    pause_asked.set()
    for _ in range(1000):
        if ("paused", None) in store.sweep_states:
            break
        threading.Event().wait(0.01)
    with pytest.raises(SweepConflict, match="still paused"):
        runner.start(REQUEST, {}, "test")
    runner.resume(sid)
    assert driver.in_run.wait(BOUND_S)  # measuring point 1 after the resume
    with pytest.raises(SweepConflict, match="still running"):
        runner.start(REQUEST, {}, "test")
    gate.set()
    assert runner.wait_ended(BOUND_S) and store.sweep_states[-1] == ("done", None)


def test_an_unexpected_error_before_any_point_marks_no_point():
    runner, store, driver, calls, _ = make()

    def broken():
        raise OSError("the simulator process did not start")

    runner.simulator.ready_future = broken
    run_to_end(runner)
    assert store.point_states == {} and ("driver.safe_stop", "unexpected error") in calls
    assert store.sweep_states == [("failed", "unexpected error: OSError: the simulator process did not start")]


def test_every_failure_is_logged_with_the_sweep_the_point_and_the_reason(caplog):
    caplog.set_level("WARNING", logger="rig.sweep.runner")
    full = StoreError("/x/rig.db", "add run", "the disk is full", "SQLITE_FULL")
    runner, store, *_ = make({(0, "single"): RigFailure("valve jammed")}, store_fail={
        "add_run": full, "set_point_state": (lambda pid, s: pid == P1 and s == "failed", full),
        "set_sweep_state": (lambda s: s == "failed", full)})
    run_to_end(runner)
    messages = [r.getMessage() for r in caplog.records]
    assert messages[0] == "sweep 7 point 0 (50 Hz, 60 %) failed: RigFailure: valve jammed"
    reason = f"the store failed, so the sweep stopped: {full}"
    assert messages[1] == f"sweep 7 point 1: {reason}"
    assert messages[2] == f"sweep 7: could not record the failure of point 1: {full}"
    assert messages[3] == f"could not record that sweep 7 is failed (point 1 (40 Hz, 60 %): {reason}): {full}"
    assert len(messages) == 4


def test_an_unexpected_error_is_logged_with_its_traceback(caplog):
    caplog.set_level("WARNING", logger="rig.sweep.runner")
    runner, store, *_ = make({(0, "prepare"): ZeroDivisionError("bug")})
    run_to_end(runner)
    record = next(r for r in caplog.records if r.getMessage() == "sweep 7 failed unexpectedly")
    assert record.exc_info is not None and record.exc_info[0] is ZeroDivisionError


def test_the_age_of_an_estop_is_counted_from_the_estop():
    gate = threading.Event()
    runner, store, driver, calls, _ = make()
    original = driver.run

    def run(valves, n, timeout_s, cancelled):  # a driver slow to notice the e-stop
        driver.in_run.set()
        assert gate.wait(BOUND_S)
        return original(valves, n, timeout_s, cancelled)

    driver.run = run
    runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    runner.estop()
    threading.Event().wait(0.3)  # a lower bound on the age, whatever the machine's speed
    with pytest.raises(SweepConflict, match="is ending") as exc:
        runner.start(REQUEST, {}, "test")
    ago = float(str(exc.value).split("requested ")[1].split(" s ago")[0])
    assert 0.3 <= ago < BOUND_S + 0.3
    gate.set()
    assert runner.wait_ended(BOUND_S) and store.sweep_states[-1] == ("aborted", "e-stop")


def test_each_point_is_marked_running_then_done_and_gets_its_own_table():
    import numpy as np

    from rig.model import command_table

    runner, store, driver, calls, _ = make()
    run_to_end(runner)
    assert set(store.point_states) == {P0, P1, P2}
    assert all(store.point_states[p] == [("running", None), ("done", None)] for p in (P0, P1, P2))
    for counts, f in zip(driver.prepared, (50.0, 40.0, 30.0)):
        assert np.array_equal(counts, command_table(f, 60.0, 1e-3).counts)
    nominal = sum(2 * round(8 / (f * 1e-3)) * 1e-3 for f in (50.0, 40.0, 30.0))
    assert runner._progress.run_seconds_total == pytest.approx(nominal)
    assert runner._progress.run_seconds_done == pytest.approx(nominal)


def test_two_failed_points_count_two_and_the_worker_stops_the_rig_with_the_abort_reason():
    runner, store, driver, calls, _ = make({(0, "single"): RigFailure("a"), (2, "dual"): RigFailure("b")})
    run_to_end(runner)
    assert runner.progress(7)["failed"] == 2 and store.sweep_states[-1] == ("done", "2 point(s) failed")
    runner2, store2, driver2, calls2, _ = make({(0, "single"): "block"})
    sid = runner2.start(REQUEST, {}, "test")
    assert driver2.in_run.wait(BOUND_S)
    runner2.abort(sid, "why")
    assert runner2.wait_ended(BOUND_S)
    assert calls2.count(("driver.safe_stop", "why")) == 2  # abort() at once, then the worker at its end


def test_a_missing_identity_is_recorded_with_why():
    runner, store, driver, *_ = make()

    def no_identity():
        raise RigFailure("SZL 0x0011 not readable")

    driver.identity = no_identity
    run_to_end(runner)
    assert store.created[4] == {"error": "SZL 0x0011 not readable", "commissioning": {"id": None, "passed": None, "note": "no record in this fake store"}}


def test_progress_and_wait_ended_of_an_idle_and_of_a_busy_runner():
    runner, store, driver, calls, _ = make({(0, "single"): "block"})
    assert runner.progress(7) is None and runner.active_id is None and runner.wait_ended(0.01)
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    assert runner.progress(sid + 1) is None and runner.progress(sid)["total"] == 3
    assert runner.wait_ended(0.05) is False  # still measuring
    runner.abort(sid)
    assert runner.wait_ended(BOUND_S) is True and runner.active_id is None


def test_a_point_that_cannot_even_be_marked_failed_is_logged(caplog):
    caplog.set_level("WARNING", logger="rig.sweep.runner")
    runner, store, *_ = make({(0, "prepare"): ZeroDivisionError("bug")},
                             store_fail={"set_point_state": (lambda pid, s: s == "failed", KeyError("gone"))})
    run_to_end(runner)
    record = next(r for r in caplog.records if r.getMessage() == "could not mark the point of sweep 7 failed")
    assert record.exc_info is not None and record.exc_info[0] is KeyError
    assert store.sweep_states[-1] == ("failed", "unexpected error: ZeroDivisionError: bug")


# ---------------------------------------------------------------- the rig not ready (issue 24)


class NotReady(RigError):
    """What PlcDriver.check_ready raises: the PLC e-stopped, in fault, or not connected."""


def test_a_start_while_the_rig_is_not_ready_is_refused_and_stores_nothing():
    runner, store, driver, calls, bus = make()
    driver.not_ready = NotReady("the PLC is e-stopped; only a person's reset clears it")
    with pytest.raises(NotReady, match="e-stopped"):
        runner.start(REQUEST, {}, "test")
    assert "store.create_sweep" not in calls.names() and "driver.prepare" not in calls.names()
    assert runner.active_id is None and kinds(bus) == []


def test_a_resume_while_the_rig_is_not_ready_is_refused_and_the_sweep_stays_paused():
    runner, store, driver, calls, bus = make(script={(0, "single"): "block-return"})
    sid = runner.start(REQUEST, {}, "test")
    assert driver.in_run.wait(BOUND_S)
    runner.pause(sid)
    driver.not_ready = NotReady("the PLC is in fault end_stop; only a person's reset clears it")
    with pytest.raises(NotReady, match="end_stop"):
        runner.resume(sid)
    assert "resume_requested" not in kinds(bus)
    runner.abort(sid)
    assert runner.wait_ended(BOUND_S)
    assert ("driver.prepare", 1) not in calls  # nothing after the refused resume


def test_a_point_is_not_prepared_while_the_rig_is_not_ready():
    """The runner asks before every point: an e-stop between points fails the point without a
    table uploaded or a run started, and a recovery that refuses ends the sweep."""
    runner, store, driver, calls, bus = make(recover_error=NotReady("recovery refused: the PLC is e-stopped"))
    asked = []

    def check_ready():
        asked.append(len(asked))
        if len(asked) == 4:  # the start (before and after the model's envelope check), point 0, then point 1
            raise NotReady("the PLC is e-stopped; only a person's reset clears it")

    driver.check_ready = check_ready
    run_to_end(runner)
    assert ("driver.prepare", 0) in calls and ("driver.prepare", 1) not in calls
    assert store.final(P1)[0] == "failed" and "e-stopped" in store.final(P1)[1]
    assert store.sweep_states[-1][0] == "failed" and "recovery refused" in store.sweep_states[-1][1]
    assert P2 not in store.point_states  # never started


def test_an_estop_while_the_model_checks_the_grid_refuses_the_start_and_stores_nothing():
    """The envelope check runs the model outside the lock for a while (issue 25): the runner asks
    the PLC again after it, so an e-stop pressed meanwhile refuses the start before anything is stored."""
    runner, store, driver, calls, bus = make()
    asked = []

    def check_ready():
        asked.append(len(asked))
        if len(asked) == 2:  # after the model's check
            raise NotReady("the PLC is e-stopped; only a person's reset clears it")

    driver.check_ready = check_ready
    with pytest.raises(NotReady, match="e-stopped"):
        runner.start(REQUEST, {}, "test")
    assert ("store.create_sweep",) not in calls and "driver.prepare" not in calls.names()
    assert runner.active_id is None


def test_a_start_whose_callers_wait_has_ended_creates_nothing():
    """The API waits a bounded time for a start; the rig process must not create (and later run)
    a sweep whose caller was already told that it is not known whether it acted."""
    import time

    from rig.sweep.runner import StartTooLate

    runner, store, driver, calls, _ = make()
    with pytest.raises(StartTooLate, match="outlasted the caller's wait"):
        runner.start(REQUEST, {}, "test", deadline_unix=time.time() - 0.01)
    assert "store.create_sweep" not in calls.names() and runner.active_id is None
    sid = runner.start(REQUEST, {}, "test", deadline_unix=time.time() + 60)
    assert runner.wait_ended(BOUND_S) and sid is not None
