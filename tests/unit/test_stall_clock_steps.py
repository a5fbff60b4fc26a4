"""rig.sim.stall.StallClock on a clock of the test's own: what it holds, and that it never runs back."""

from __future__ import annotations

import pytest

from rig.sim.stall import StallClock


class FakeTime:
    def __init__(self):
        self.t = 100.0
        self.before_reading = None  # called inside a reading, before it returns (a monitor between two reads)

    def __call__(self) -> float:
        if self.before_reading is not None:
            hook, self.before_reading = self.before_reading, None
            hook()
        return self.t


def _clock():
    ft = FakeTime()
    return ft, StallClock(period_s=0.01, allowance_s=0.05, time_source=ft).start(thread=False)


def test_a_stall_beyond_the_allowance_is_held_and_the_clock_runs_on_after_it():
    ft, clock = _clock()
    c0 = clock.now()
    ft.t += 0.8  # the process stood still; the monitor has not woken yet
    assert clock.now() == pytest.approx(c0 + 0.05)  # held already: only the allowance counts
    clock.observe(ft.t)
    assert clock.now() == pytest.approx(c0 + 0.05) and clock.held_s == pytest.approx(0.75) and clock.stalls == 1
    ft.t += 0.01
    clock.observe(ft.t)  # on time
    assert clock.now() == pytest.approx(c0 + 0.06) and clock.stalls == 1


def test_wake_ups_on_time_hold_nothing():
    ft, clock = _clock()
    c0 = clock.now()
    for _ in range(100):
        ft.t += 0.01
        clock.observe(ft.t)
    assert clock.now() == pytest.approx(c0 + 1.0) and clock.held_s == 0.0


@pytest.mark.parametrize("late", [0.0, 0.001, 0.04])
def test_a_stall_booked_during_a_reading_never_turns_the_clock_back(late):
    ft, clock = _clock()
    ft.t += 0.8
    before = clock.now()

    def monitor_wakes():  # the monitor books the stall between the reading's two reads
        ft.t += late
        clock.observe(ft.t)

    ft.before_reading = monitor_wakes
    during = clock.now()
    after = clock.now()
    ft.t += 0.02
    later = clock.now()
    assert before <= during <= after < later


def test_stopped_it_is_the_monotonic_clock_less_what_was_held():
    ft, clock = _clock()
    ft.t += 0.5
    clock.observe(ft.t)
    clock.stop()
    c = clock.now()
    ft.t += 0.3
    assert clock.now() == pytest.approx(c + 0.3)
