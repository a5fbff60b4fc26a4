"""What the sweep runner hands to each collaborator for a measured point, in milliseconds (issue 17).

tests/unit/test_sweep_runner_safety.py checks the runner's control and failure paths and replaces
the measurement maths; this file checks the data flow of ``_run_point``: every argument of
``simulator.submit``, ``driver.run``, ``inbox.wait_for``, ``store.add_run``, ``SweepRun``,
``run_harmonics``, ``point_metrics`` and both ``store.set_metrics`` calls, and the events. The
expected values are computed here from the spec (model.md §5: U sin(2π f n Ts) in INT counts,
±27648 = ±10 V; a run of N periods is round(N / (f Ts)) samples), not with the runner's helpers.
The PLC period is 2 ms, not the 1 ms default, so that a period dropped anywhere shows.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import Future
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rig.errors import RigError
from rig.model import load_params
from rig.store.errors import StoreError
from rig.sweep import runner as runner_mod
from rig.sweep.events import EventBus
from rig.sweep.inbox import Arrival
from rig.protocol.request import SweepRequest
from rig.sweep.runner import RunnerSettings, SweepRunner

pytestmark = pytest.mark.timeout(60)
BOUND_S = 10.0  # generous: a condition, never a speed
TS = 2e-3  # the PLC period of these tests
PERIODS = 6
REQUEST = SweepRequest(frequencies_hz=[50.0, 25.0], commands_pct=[60.0], periods=PERIODS, unattended=True)
P0, P1 = 100, 101
SETTINGS = dict(export_timeout_s=4.5, run_timeout_factor=2.5, run_timeout_margin_s=7.0)


def expected_counts(f: float, c: float) -> np.ndarray:
    """One period of U sin(2π f k Ts) in INT counts (both frequencies here have whole periods)."""
    per_period = round(1 / (f * TS))
    k = np.arange(per_period)
    return np.round(27648 * c / 100 * np.sin(2 * np.pi * f * k * TS)).astype(np.int16)


def expected_samples(f: float) -> int:
    return round(PERIODS / (f * TS))  # 50 Hz: 60, 25 Hz: 120


class RigFailure(RigError):
    pass


class Recorder:
    """Store, driver, inbox and simulator in one: every call with all its arguments."""

    def __init__(self, script=None, fail_add_run_of=None):
        self.calls: list[tuple] = []
        self.script = dict(script or {})
        self.fail_add_run_of = fail_add_run_of
        self.point = -1
        self.run_id = 0
        self.records: dict[int, object] = {}
        self.progress_in_run: list = []
        self.runner: SweepRunner | None = None
        self.sim_results: list[dict] = []

    # store
    def latest_commissioning(self):
        return None

    def create_sweep(self, label, request, config, version, identity, model_id=None, confirms_model_id=None):
        self.calls.append(("create_sweep", model_id, confirms_model_id))
        return 7

    def add_points(self, sweep_id, points):
        return [100 + i for i in range(len(points))]

    def set_point_state(self, pid, state, reason=None):
        self.calls.append(("set_point_state", pid, state, reason))

    def set_sweep_state(self, sid, state, reason=None):
        self.calls.append(("set_sweep_state", sid, state, reason))

    def add_run(self, pid, valves, record, name, counts, periods):
        self.calls.append(("add_run", pid, valves, record, name, np.array(counts), periods))
        if pid == self.fail_add_run_of:
            raise StoreError("/x/rig.db", "add run", "the disk is full", "SQLITE_FULL")

    def set_metrics(self, pid, kind, summary, curves):
        self.calls.append(("set_metrics", pid, kind, summary, curves))

    # driver
    def identity(self):
        return {}

    def prepare(self, counts):
        self.point += 1
        self.calls.append(("prepare", np.array(counts)))

    def run(self, valves, n, timeout_s, cancelled):
        self.calls.append(("run", valves, n, timeout_s, cancelled))
        self.progress_in_run.append(self.runner.progress(7)["current"])
        err = self.script.get((self.point, valves))
        if err is not None:
            raise err
        self.run_id += 1
        return self.run_id

    def safe_stop(self, reason):
        self.calls.append(("safe_stop", reason))

    def recover(self, timeout_s):
        self.calls.append(("recover", timeout_s))
        return ""

    def check_ready(self):
        pass

    # inbox
    def wait_for(self, run_id, timeout_s, cancelled=None, on_wait=None):
        self.calls.append(("wait_for", run_id, timeout_s, cancelled, on_wait))
        self.records[run_id] = SimpleNamespace(run_id=run_id)  # a distinct record per run
        return Arrival(Path("/inbox") / f"export_{run_id:03d}.txt", self.records[run_id])

    # simulator
    def ready_future(self):
        fut: Future = Future()
        fut.set_result(True)
        return fut

    def submit(self, counts, n, f, periods, params=None):
        self.calls.append(("submit", np.array(counts), n, f, periods, params))
        result = {"summary": {"gain_s": f / 100}, "curves": {"t": [f]}}
        self.sim_results.append(result)
        fut: Future = Future()
        fut.set_result(result)
        return fut

    def of(self, name: str) -> list[tuple]:
        return [c[1:] for c in self.calls if c[0] == name]


class Metrics:
    def __init__(self, single, dual):
        self.single, self.dual = single, dual

    def summary(self):
        return {"gain_s": 0.5, "from": [self.single, self.dual]}

    def curves(self):
        return {"curve": [self.single, self.dual]}


@pytest.fixture
def maths(monkeypatch):
    """run_harmonics and point_metrics replaced by recorders (their maths is tested elsewhere)."""
    seen = SimpleNamespace(harmonics=[], metrics=[])

    def run_harmonics(run, plc_period):
        seen.harmonics.append((run, plc_period))
        return f"harmonics of {run.file}"

    def point_metrics(single, dual):
        seen.metrics.append((single, dual))
        return Metrics(single, dual)

    monkeypatch.setattr(runner_mod, "run_harmonics", run_harmonics)
    monkeypatch.setattr(runner_mod, "point_metrics", point_metrics)
    return seen


def make(rec: Recorder, settings: RunnerSettings | None = None):
    params = load_params().model_copy(update={"plc_period": TS})
    bus = EventBus()
    runner = SweepRunner(rec, rec, rec, rec, bus, params, settings or RunnerSettings(**SETTINGS))
    rec.runner = runner
    return runner, bus


def run_to_end(runner, model=None):
    runner.start(REQUEST, {}, "test", model=model)
    assert runner.wait_ended(BOUND_S), "the sweep did not end"


def test_the_simulator_gets_each_points_table_run_length_frequency_and_periods(maths):
    rec = Recorder()
    runner, _ = make(rec)
    run_to_end(runner)
    submitted = rec.of("submit")
    assert len(submitted) == 2
    for (counts, n, f, periods, params), f_exp in zip(submitted, (50.0, 25.0)):
        assert np.array_equal(counts, expected_counts(f_exp, 60.0))
        assert (n, f, periods, params) == (expected_samples(f_exp), f_exp, PERIODS, None)
    prepared = [c[0] for c in rec.of("prepare")]
    assert all(np.array_equal(p, expected_counts(f, 60.0)) for p, f in zip(prepared, (50.0, 25.0)))


def test_the_simulator_runs_the_model_version_of_the_sweep(maths):
    rec = Recorder()
    runner, _ = make(rec)
    version = load_params().model_copy(update={"plc_period": TS})  # a model version of its own
    run_to_end(runner, model=lambda: SimpleNamespace(id=3, confirms=2, params=version))
    assert rec.of("create_sweep") == [(3, 2)]
    assert [c[4] is version for c in rec.of("submit")] == [True, True]


def test_each_run_gets_its_length_a_timeout_from_the_settings_and_the_abort_event(maths):
    rec = Recorder()
    runner, _ = make(rec)
    run_to_end(runner)
    runs = rec.of("run")
    assert [(v, n) for v, n, *_ in runs] == [("single", 60), ("dual", 60), ("single", 120), ("dual", 120)]
    for _valves, n, timeout_s, cancelled in runs:
        # nominal n Ts seconds, times the factor, plus the margin (homing)
        assert timeout_s == pytest.approx(n * TS * 2.5 + 7.0, rel=1e-12)
        assert cancelled is runner._abort
    assert rec.progress_in_run == [
        {"index": 0, "frequency_hz": 50.0, "command_pct": 60.0, "run": "single"},
        {"index": 0, "frequency_hz": 50.0, "command_pct": 60.0, "run": "dual"},
        {"index": 1, "frequency_hz": 25.0, "command_pct": 60.0, "run": "single"},
        {"index": 1, "frequency_hz": 25.0, "command_pct": 60.0, "run": "dual"},
    ]


def test_the_export_wait_is_cancelled_by_an_abort_and_shows_life(maths):
    rec = Recorder()
    runner, _ = make(rec)
    run_to_end(runner)
    waits = rec.of("wait_for")
    assert [w[0] for w in waits] == [1, 2, 3, 4] and all(w[1] == 4.5 for w in waits)
    assert all(w[2] is runner._abort for w in waits)
    assert all(w[3] == runner.tick for w in waits)


def test_each_runs_record_is_stored_with_its_file_table_and_periods(maths):
    rec = Recorder()
    runner, _ = make(rec)
    run_to_end(runner)
    added = rec.of("add_run")
    assert [(pid, valves, name, periods) for pid, valves, _, name, _, periods in added] == [
        (P0, "single", "export_001.txt", PERIODS), (P0, "dual", "export_002.txt", PERIODS),
        (P1, "single", "export_003.txt", PERIODS), (P1, "dual", "export_004.txt", PERIODS)]
    for (_pid, _, record, name, counts, _), f in zip(added, (50.0, 50.0, 25.0, 25.0)):
        assert record is rec.records[int(name[7:10])]
        assert np.array_equal(counts, expected_counts(f, 60.0))


def test_each_run_is_analysed_as_the_run_it_was(maths):
    rec = Recorder()
    runner, _ = make(rec)
    run_to_end(runner)
    assert len(maths.harmonics) == 4
    for (run, period), rid, f, valves in zip(maths.harmonics, (1, 2, 3, 4), (50.0, 50.0, 25.0, 25.0),
                                             ("single", "dual") * 2):
        assert (run.file, run.frequency_hz, run.command_pct, run.valves, run.periods) == (
            f"export_{rid:03d}.txt", f, 60.0, valves, PERIODS)
        assert run.record is rec.records[rid]
        assert period == TS
    assert maths.metrics == [("harmonics of export_001.txt", "harmonics of export_002.txt"),
                             ("harmonics of export_003.txt", "harmonics of export_004.txt")]


def test_both_metrics_are_stored_and_published_with_the_point(maths):
    rec = Recorder()
    runner, bus = make(rec)
    run_to_end(runner)
    stored = rec.of("set_metrics")
    m0, m1 = (Metrics(f"harmonics of export_{a:03d}.txt", f"harmonics of export_{b:03d}.txt") for a, b in ((1, 2), (3, 4)))
    assert stored == [
        (P0, "measured", m0.summary(), m0.curves()), (P0, "simulated", {"gain_s": 0.5}, {"t": [50.0]}),
        (P1, "measured", m1.summary(), m1.curves()), (P1, "simulated", {"gain_s": 0.25}, {"t": [25.0]})]
    done = [e.data for e in bus.since(0) if e.kind == "point_done"]
    assert [(d["sweep_id"], d["index"], d["frequency_hz"], d["command_pct"]) for d in done] == [
        (7, 0, 50.0, 60.0), (7, 1, 25.0, 60.0)]
    assert [d["measured"] for d in done] == [m0.summary(), m1.summary()]
    assert [d["simulated"] for d in done] == [{"gain_s": 0.5}, {"gain_s": 0.25}]
    # the progress as it stands when the point is published: this point not yet counted done
    assert done[0]["progress"] == {"done": 0, "failed": 0, "total": 2, "eta_s": None, "current": {
        "index": 0, "frequency_hz": 50.0, "command_pct": 60.0, "run": "dual"}}
    second = dict(done[1]["progress"])
    assert second.pop("eta_s") is not None
    assert second == {"done": 1, "failed": 0, "total": 2, "current": {
        "index": 1, "frequency_hz": 25.0, "command_pct": 60.0, "run": "dual"}}
    assert all(rec.calls.index(("set_point_state", p, "done", None)) > rec.calls.index(
        ("set_metrics", p, "simulated", *stored[2 * i + 1][2:])) for i, p in enumerate((P0, P1)))


class SteppedClock:
    """The runner's ``time``: monotonic() stands still until the test moves it."""

    def __init__(self, t: float):
        self.t = t

    def monotonic(self) -> float:
        return self.t


def test_the_simulation_lead_is_the_time_from_the_models_result_to_the_measurements_end(maths, monkeypatch):
    clock = SteppedClock(1000.0)
    monkeypatch.setattr(runner_mod, "time", clock)
    rec = Recorder()
    original = rec.wait_for

    def wait_for(run_id, timeout_s, cancelled=None, on_wait=None):
        clock.t += 0.123456  # each export arrives 0.123456 s after the last event
        return original(run_id, timeout_s, cancelled, on_wait)

    rec.wait_for = wait_for
    runner, bus = make(rec)
    run_to_end(runner)
    leads = [e.data["simulation_lead_s"] for e in bus.since(0) if e.kind == "point_done"]
    # the model's result was in at submit (clock 1000, then 1000 + 2 x 0.123456); two exports later
    # the measurement ended: the lead is 2 x 0.123456 s, rounded to 0.1 ms
    assert leads == [round(2 * 0.123456, 4), round(2 * 0.123456, 4)] == [0.2469, 0.2469]


class CallbackNotYetRun(Future):
    """A future whose done callbacks have not run when its result is read: Future.set_result wakes the
    waiters first and runs the callbacks after, so a waiter can see the result before them."""

    def add_done_callback(self, fn):
        self.deferred = fn


@pytest.mark.parametrize("future_type", [Future, CallbackNotYetRun])
def test_a_model_result_that_comes_after_the_measurement_has_a_negative_lead(maths, monkeypatch, future_type):
    clock = SteppedClock(50.0)
    monkeypatch.setattr(runner_mod, "time", clock)
    rec = Recorder()
    pending: list[Future] = []
    measured = threading.Event()  # point_metrics runs once the measurement's end is taken
    fake_metrics = runner_mod.point_metrics

    def point_metrics(single, dual):
        measured.set()
        return fake_metrics(single, dual)

    monkeypatch.setattr(runner_mod, "point_metrics", point_metrics)

    def submit(counts, n, f, periods, params=None):
        fut: Future = future_type()
        pending.append(fut)
        return fut

    def finish_later():  # the model ends 3.25 s (on the runner's clock) after the measurement
        assert measured.wait(BOUND_S)
        clock.t += 3.25
        pending[-1].set_result({"summary": {}, "curves": {}})

    rec.submit = submit
    runner, bus = make(rec)
    helper = threading.Thread(target=finish_later, daemon=True)
    helper.start()
    runner.start(SweepRequest(frequencies_hz=[50.0], commands_pct=[60.0], periods=PERIODS, unattended=True), {}, "test")
    assert runner.wait_ended(BOUND_S)
    helper.join(BOUND_S)
    leads = [e.data["simulation_lead_s"] for e in bus.since(0) if e.kind == "point_done"]
    assert leads == [-3.25]


def test_a_store_failure_after_a_failed_point_counts_both_failures(maths):
    rec = Recorder(script={(0, "dual"): RigFailure("valve jammed")}, fail_add_run_of=P1)
    runner, bus = make(rec)
    run_to_end(runner)
    assert runner.progress(7)["failed"] == 2 and runner.progress(7)["done"] == 0
    assert rec.calls[-1][:3] == ("set_sweep_state", 7, "failed")
    assert [e.data["index"] for e in bus.since(0) if e.kind == "point_failed"] == [0, 1]


def test_an_abort_between_the_single_and_the_dual_run_ends_the_sweep_with_its_reason(maths):
    rec = Recorder()
    runner, bus = make(rec)
    original = rec.add_run

    def add_run(pid, valves, record, name, counts, periods):
        original(pid, valves, record, name, counts, periods)
        if valves == "single":  # the single run is stored; the dual one has not started
            runner.abort(7, "between the runs")

    rec.add_run = add_run
    run_to_end(runner)
    assert [c[0] for c in rec.of("run")] == ["single"]
    assert rec.calls[-1] == ("set_sweep_state", 7, "aborted", "between the runs")
    assert ("set_point_state", P0, "failed", "not finished: between the runs") in rec.calls
    assert rec.of("safe_stop") == [("between the runs",), ("between the runs",)]  # abort(), then the worker


class NeverReady(Recorder):
    def ready_future(self):
        return Future()  # the simulator process never comes up


def test_a_simulator_that_never_gets_ready_fails_the_sweep_after_its_timeout(maths):
    rec = NeverReady()
    runner, _ = make(rec, RunnerSettings(**SETTINGS, simulation_timeout_s=0.05))
    run_to_end(runner)
    assert rec.of("prepare") == [] and rec.of("run") == [] and rec.of("safe_stop") == [("unexpected error",)]
    assert rec.calls[-1][:3] == ("set_sweep_state", 7, "failed") and "TimeoutError" in rec.calls[-1][3]
    assert "the model's process (start-up) gave no result within 0.05 s" in rec.calls[-1][3]  # says what, not "TimeoutError: "


def test_a_simulation_that_never_ends_fails_the_point_after_its_timeout(maths):
    rec = Recorder()
    rec.submit = lambda counts, n, f, periods, params=None: Future()  # the model run never finishes
    runner, bus = make(rec, RunnerSettings(**SETTINGS, simulation_timeout_s=0.05))
    run_to_end(runner)
    assert [c[0] for c in rec.of("run")] == ["single", "dual"]  # measured, then waited for the model
    assert rec.of("set_metrics") == [] and rec.of("safe_stop") == [("unexpected error",)]
    assert rec.calls[-2][:3] == ("set_point_state", P0, "failed") and "TimeoutError" in rec.calls[-2][3]
    assert "the model run of this point gave no result within 0.05 s" in rec.calls[-2][3]
    assert rec.calls[-1][:3] == ("set_sweep_state", 7, "failed")
    assert [e for e in bus.since(0) if e.kind == "point_done"] == []


def test_the_expected_values_of_this_file_follow_the_spec():
    """The independent expectations above, checked once by hand: 50 Hz at 2 ms is 10 samples a period."""
    c = expected_counts(50.0, 60.0)
    assert c.size == 10 and c[0] == 0 and c[5] == 0
    assert c[1] == round(16588.8 * math.sin(math.pi / 5)) == 9751
    assert expected_samples(50.0) == 60 and expected_samples(25.0) == 120


def test_a_paused_sweep_keeps_showing_life_so_the_heartbeat_holds(maths):
    """While paused at a point boundary the sweep thread holds the lease: it must stamp it from its
    wait (every 100 ms), or the heartbeat stops and the PLC's watchdog faults the paused rig."""
    rec = Recorder()
    runner, _ = make(rec)
    paused, ticks_in_pause = threading.Event(), threading.Semaphore(0)
    original = rec.set_sweep_state

    def set_sweep_state(sid, state, reason=None):
        original(sid, state, reason)
        if state == "paused":
            paused.set()

    rec.set_sweep_state = set_sweep_state
    in_run, gate = threading.Event(), threading.Event()
    original_run = rec.run

    def run(valves, n, timeout_s, cancelled):  # the first run waits until the pause is asked for
        if not in_run.is_set():
            in_run.set()
            assert gate.wait(BOUND_S)
        return original_run(valves, n, timeout_s, cancelled)

    rec.run = run
    runner.on_tick = lambda: ticks_in_pause.release() if paused.is_set() else None
    runner.start(REQUEST, {}, "test")
    assert in_run.wait(BOUND_S)
    runner.pause(7)  # taken at the next point boundary, after point 0
    gate.set()
    assert paused.wait(BOUND_S)
    assert all(ticks_in_pause.acquire(timeout=BOUND_S) for _ in range(3))  # the wait shows life, again and again
    runner.resume(7)
    assert runner.wait_ended(BOUND_S)


def test_the_drivers_heartbeat_is_bound_to_the_sweeps_lease():
    rec = Recorder()
    bound = []
    rec.bind_lease = lambda alive, tick: bound.append((alive, tick))
    runner, _ = make(rec)
    assert bound == [(runner._may_beat, runner.tick)]  # the lease and the operator's presence (tests/unit/test_presence.py)


def test_a_model_that_comes_up_after_several_waits_is_still_waited_for(maths):
    """_result polls in 100 ms steps until its own deadline: a simulator ready after three of them
    (resolved from the third proof of life) starts the sweep."""
    rec = Recorder()
    ready: Future = Future()
    rec.ready_future = lambda: ready
    runner, _ = make(rec)
    ticks = []

    def tick():
        ticks.append(1)
        if len(ticks) == 3 and not ready.done():
            ready.set_result(True)

    runner.on_tick = tick
    run_to_end(runner)
    assert len(ticks) >= 3 and rec.calls[-1] == ("set_sweep_state", 7, "done", None)


# ---------------------------------------------------------------- _result's polls, on a scripted clock
class PolledFuture:
    """A future that is not done for its first ``polls`` waits: each wait moves the runner's stepped
    clock on by exactly the timeout it was given (as a real wait would), and is recorded."""

    def __init__(self, clock: SteppedClock, polls: int, result=None):
        self.clock, self.polls, self.result_value = clock, polls, result
        self.waits: list[float | None] = []

    def result(self, timeout=None):
        self.waits.append(timeout)
        assert len(self.waits) <= 20, "polled on and on"  # a deadline missed would poll forever
        if len(self.waits) > self.polls:
            return self.result_value
        self.clock.t += timeout
        raise runner_mod.FutureTimeout()


def held_runner(monkeypatch, t0: float):
    """A runner whose lease the test thread holds (so its proofs of life count), on a stepped clock."""
    clock = SteppedClock(t0)
    monkeypatch.setattr(runner_mod, "time", clock)
    runner, _ = make(Recorder())
    runner.lease.hold()
    ticks: list[float] = []
    runner.on_tick = lambda: ticks.append(clock.t)
    return runner, clock, ticks


def test_a_result_with_a_timeout_is_polled_in_100_ms_steps_and_the_last_only_up_to_the_deadline(monkeypatch):
    """0.25 s from t = 0: waits of 0.1 s, 0.1 s, then the 0.05 s left (0.25 - 0.2 is exact in
    binary), the deadline reached exactly and the model's process named; a proof of life before
    each wait, and no wait past the deadline."""
    runner, clock, ticks = held_runner(monkeypatch, 0.0)
    fut = PolledFuture(clock, polls=99)
    with pytest.raises(runner_mod.FutureTimeout) as err:
        runner._result(fut, 0.25, "the model's process (start-up)")
    assert str(err.value) == ("the model's process (start-up) gave no result within 0.25 s "
                              "([sweep] simulation_timeout_s)")
    assert fut.waits == [0.1, 0.1, 0.25 - 0.2] and clock.t == 0.25
    assert ticks == [0.0, 0.1, 0.2]


def test_a_result_that_comes_in_time_is_returned_after_the_polls_it_took(monkeypatch):
    runner, clock, ticks = held_runner(monkeypatch, 500.0)
    fut = PolledFuture(clock, polls=2, result={"summary": {}})
    assert runner._result(fut, 10.0, "the model") == {"summary": {}}
    assert fut.waits == [0.1, 0.1, 0.1] and len(ticks) == 3


def test_a_result_without_a_timeout_is_waited_for_in_100_ms_steps_however_long(monkeypatch):
    """timeout=None: no deadline, a proof of life every 100 ms until the result is in."""
    runner, clock, ticks = held_runner(monkeypatch, 0.0)
    fut = PolledFuture(clock, polls=15, result="ready")
    assert runner._result(fut, None, "the model") == "ready"
    assert fut.waits == [0.1] * 16 and len(ticks) == 16


class ScriptedResume:
    """The runner's resume event: cleared (paused), and set after ``waits`` waits time out; records
    each wait's timeout."""

    def __init__(self, waits: int):
        self.left = waits
        self.timeouts: list[float | None] = []

    def is_set(self) -> bool:
        return False

    def wait(self, timeout=None) -> bool:
        self.timeouts.append(timeout)
        assert len(self.timeouts) <= 20, "waited on and on"
        self.left -= 1
        return self.left < 0


def test_a_paused_boundary_waits_in_100_ms_steps_with_a_proof_of_life_after_each(monkeypatch):
    """Paused for three waits: each is 100 ms (the lease's 1.5 s bound needs a stamp well within
    it), with a proof of life after each that timed out; then the sweep is running again."""
    runner, clock, ticks = held_runner(monkeypatch, 0.0)
    rec = runner.store
    runner._progress = runner_mod.Progress(sweep_id=7, total=2)
    runner._resume = ScriptedResume(waits=3)
    runner._checkpoint(7)
    assert runner._resume.timeouts == [0.1] * 4
    assert len(ticks) == 1 + 3  # the boundary's own, then one per wait that timed out
    assert rec.of("set_sweep_state") == [(7, "paused", None), (7, "running", None)]
    assert runner._progress.paused is False
