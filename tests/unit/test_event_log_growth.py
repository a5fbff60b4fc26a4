"""Issue 25 item 9: repeated e-stops while one is latched add no row each to the live log, and the
log (``stream``) is pruned to its stated retention (docs/store.md)."""

from __future__ import annotations

import time
from types import SimpleNamespace

from rig.model.params import load_params
from rig.store import Store
from rig.store import eventlog as store_mod
from rig.sweep.core import RigCore
from rig.sweep.events import EventBus
from rig.sweep.runner import SweepRunner


class Driver:
    def __init__(self):
        self.estops = 0
        self.resets = 0

    def estop(self):
        self.estops += 1

    def reset(self):
        self.resets += 1

    def bind_lease(self, alive, on_poll):
        pass


def _runner():
    driver, bus = Driver(), EventBus()
    return SweepRunner(None, driver, None, None, bus, load_params()), driver, bus


def _estops(bus):
    return [e for e in bus.since(0) if e.kind == "estop"]


def test_repeated_estops_while_one_is_latched_are_one_event_and_every_one_reaches_the_plc():
    runner, driver, bus = _runner()
    for _ in range(500):
        assert runner.estop() is None
    assert driver.estops == 500  # the PLC is told every time: coalescing is of the log only
    assert len(_estops(bus)) == 1 and runner.estops_coalesced == 499


def test_after_a_reset_the_next_estop_is_news_again():
    runner, driver, bus = _runner()
    runner.estop()
    runner.estop()
    core = SimpleNamespace(runner=runner, driver=driver)
    RigCore.reset(core)  # a person's reset (POST /api/reset): the driver's reset, and the latch cleared
    assert driver.resets == 1
    runner.estop()
    assert len(_estops(bus)) == 2


def test_the_live_log_is_pruned_to_its_retention(tmp_path, monkeypatch):
    monkeypatch.setattr(store_mod, "STREAM_KEEP_EVENTS", 50)
    monkeypatch.setattr(store_mod, "STREAM_PRUNE_EVERY", 20)
    store = Store(tmp_path / "rig.db")
    try:
        ids = [store.append_stream("estop", None, {"sweep_id": None})[0] for _ in range(400)]
        rows = store.stream_after(0, 10_000)
        assert ids == sorted(ids) and len(set(ids)) == 400  # ids never reused
        assert 50 <= len(rows) <= 50 + 20 and rows[-1][0] == ids[-1]  # the newest kept, the old pruned
        assert store.stream_last_id() == ids[-1]
    finally:
        store.close()


def test_events_older_than_the_retention_time_are_pruned(tmp_path, monkeypatch):
    monkeypatch.setattr(store_mod, "STREAM_PRUNE_EVERY", 10)
    store = Store(tmp_path / "rig.db")
    try:
        real = time.time
        monkeypatch.setattr(store_mod.time, "time", lambda: real() - store_mod.STREAM_KEEP_S - 60)
        for _ in range(5):
            store.append_stream("estop", None, {"sweep_id": None})
        monkeypatch.setattr(store_mod.time, "time", real)
        for _ in range(5):
            store.append_stream("estop", None, {"sweep_id": None})
        assert len(store.stream_after(0, 100)) == 5  # the five from over 30 days ago are gone
    finally:
        store.close()
