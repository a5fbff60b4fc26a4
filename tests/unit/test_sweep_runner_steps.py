"""The sweep thread's steps between the PLC's waits keep the lease while they run, and only for
their bound (rig.sweep.runner: ``_step``).

A 5 Hz run of 200 periods has a record of a million samples: storing it, its harmonics, the
point's metrics and a target's correction ran in the sweep thread, which showed no life
meanwhile, so the lease (1.5 s) lapsed, the heartbeat stopped and the watchdog faulted the rig:
every long run failed (tests/integration/test_long_run.py runs one). Here the lease runs on a
clock the test moves, so "longer than the lease" costs no real time.
"""

from __future__ import annotations

import threading

import pytest

from rig.sweep.lease import Lease
from rig.sweep.runner import Progress, RunnerSettings
from tests.unit.test_sweep_runner_safety import BOUND_S, P0, REQUEST, make, no_measurement_maths  # noqa: F401

pytestmark = pytest.mark.timeout(60)


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def with_lease_clock(runner, bound_s: float = 1.5) -> Clock:
    clock = Clock()
    runner.lease = Lease(bound_s, clock=clock)
    return clock


def test_a_record_that_takes_longer_than_the_lease_to_store_keeps_the_lease_and_the_sweep_completes():
    """Storing point 0's single record takes 4 s of the lease's clock (> 1.5 s): 8 moves of 0.5 s,
    each followed by a proof of life from the sweep thread. The heartbeat's question (alive()) is
    answered yes throughout, the lease never expires, and every point is done."""
    runner, store, driver, calls, bus = make()
    clock = with_lease_clock(runner)
    ticks = threading.Semaphore(0)
    runner.on_tick = ticks.release
    original = store.add_run
    answers: list[bool] = []

    def slow_add_run(pid, valves, record, name, counts, periods):
        if (pid, valves) == (P0, "single"):
            for _ in range(8):
                while ticks.acquire(blocking=False):
                    pass
                clock.t += 0.5
                # before the fix this ran in the sweep thread itself, which could not tick meanwhile
                assert ticks.acquire(timeout=2.0), "the sweep thread shows no life while the record is stored"
                answers.append(runner.lease.alive())
        return original(pid, valves, record, name, counts, periods)

    store.add_run = slow_add_run
    runner.start(REQUEST, {}, "test")
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("done", None), store.sweep_states
    assert [store.final(p)[0] for p in (100, 101, 102)] == ["done"] * 3
    assert answers == [True] * 8 and runner.lease.expired_count == 0


@pytest.mark.parametrize("slow", ["harmonics", "metrics"])
def test_the_harmonics_and_the_metrics_are_steps_too(monkeypatch, slow):
    """The same for a run's harmonics and for the point's metrics (each 3 s of the lease's clock)."""
    from rig.sweep import runner as runner_mod

    runner, store, driver, calls, bus = make()
    clock = with_lease_clock(runner)
    ticks = threading.Semaphore(0)
    runner.on_tick = ticks.release
    name = "run_harmonics" if slow == "harmonics" else "point_metrics"
    fast = getattr(runner_mod, name)
    done = []

    def slow_fn(*args):
        if not done:
            for _ in range(6):
                while ticks.acquire(blocking=False):
                    pass
                clock.t += 0.5
                assert ticks.acquire(timeout=2.0), f"no life from the sweep thread during {name}"
            done.append(runner.lease.alive())
        return fast(*args)

    monkeypatch.setattr(runner_mod, name, slow_fn)
    runner.start(REQUEST, {}, "test")
    assert runner.wait_ended(BOUND_S)
    assert store.sweep_states[-1] == ("done", None) and done == [True] and runner.lease.expired_count == 0


def test_a_target_correction_is_a_step():
    """A target's correction (``decide``, the model's Jacobian in a target sweep) shows life as well."""
    runner, store, driver, calls, bus = make()
    clock = with_lease_clock(runner)
    ticks = threading.Semaphore(0)
    runner.on_tick = ticks.release
    runner.lease.hold()  # the test thread stands in for the sweep thread
    runner._progress = Progress(sweep_id=7, total=1)

    def decide(harmonics):
        for _ in range(6):
            while ticks.acquire(blocking=False):
                pass
            clock.t += 0.5
            assert ticks.acquire(timeout=2.0), "no life during the target's correction"
        return None

    assert runner._run_point(7, P0, 0, 50.0, 60.0, 8, decide) is True
    assert runner.lease.alive() and runner.lease.expired_count == 0


def test_a_hung_step_is_given_up_at_its_bound_and_then_the_lease_lapses():
    """The store hangs: storing the first record never returns, nor does anything after it. The
    sweep thread waits for the step, showing life, only up to ``step_timeout_s``; then it puts the
    outputs to 0 and tries to record the failure, which hangs in the same store. From then on
    nothing shows life for it (the hung step's thread holds nothing of the lease): the lease
    lapses, so the heartbeat stops and the PLC's watchdog zeroes the outputs."""
    runner, store, driver, calls, bus = make(settings=RunnerSettings(recover_timeout_s=3.5, export_timeout_s=4.5,
                                                                     step_timeout_s=0.3))
    clock = with_lease_clock(runner)
    release, in_failure = threading.Event(), threading.Event()
    failure_reasons = []

    def hung_add_run(*args, **kwargs):
        runner.tick()  # a step's own proofs of life do not count: it is not the sweep thread
        release.wait(BOUND_S * 3)

    original_state = store.set_point_state

    def hung_set_point_state(pid, state, reason=None):
        if state == "failed":
            failure_reasons.append(reason)
            in_failure.set()
            release.wait(BOUND_S * 3)
        original_state(pid, state, reason)

    store.add_run = hung_add_run
    store.set_point_state = hung_set_point_state
    runner.start(REQUEST, {}, "test")
    assert in_failure.wait(BOUND_S), "the hung step was never given up"
    assert runner.lease.alive()  # shown life for up to the step's bound, not longer
    clock.t += 1.6  # past the lease's bound with the sweep thread stuck in the store
    assert not runner.lease.alive() and runner.lease.expired_count == 1
    assert ("driver.safe_stop", "unexpected error") in calls  # the outputs first
    assert "storing the single run's record gave no result within 0.3 s ([sweep] step_timeout_s)" in failure_reasons[0]
    release.set()
    assert runner.wait_ended(BOUND_S)
    state, reason = store.sweep_states[-1]
    assert state == "failed" and "StepTimeout: storing the single run's record gave no result within 0.3 s" in reason
    assert ("driver.run", 0, "dual") not in calls
