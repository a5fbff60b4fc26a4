"""Issue 25 item 10: GET /api/sweeps/{id}/points/{i}?model=N caches its failures as well as its
results, and computes one at a time (a few more wait; the rest are refused at once), so an <img>
tag on any page cannot load the rig host."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest

import rig.sweep.simulator as simulator_mod
from rig.model.params import DEFAULT_CONFIG, load_params
from rig.sim.testing import wait_until
from rig.store import Store
from rig.store import model_versions as stored
from rig.api import confirmation as conf
from rig.api.confirmation import ResimulationBusy, ResimulationFailed, resimulated_point

BASE = load_params(DEFAULT_CONFIG)


@pytest.fixture
def service(tmp_path):
    conf._CACHE.clear()
    store = Store(tmp_path / "rig.db")
    sid = store.create_sweep("s", {"frequencies_hz": [50, 40, 30, 20], "commands_pct": [20], "periods": 5}, {}, "t", {})
    store.add_points(sid, [(50, 20), (40, 20), (30, 20), (20, 20)])
    store.set_sweep_state(sid, "running")  # a sweep runs before it is done (rig.protocol.states)
    store.set_sweep_state(sid, "done")
    yield SimpleNamespace(store=store, params=BASE, sid=sid)
    store.close()
    conf._CACHE.clear()


def _version(store, values) -> int:
    return stored.create_version(store, label="v", source="manual", parameters=values,
                                 baseline=BASE.model_dump(mode="json"), created_by="me", software_version="t")


def test_a_failure_is_cached_like_a_result(service, monkeypatch):
    vid = _version(service.store, {"mass": 0.01, "coulomb_friction": 5000.0})  # too stiff to integrate
    calls = []
    real = simulator_mod.simulate_point_from_counts
    monkeypatch.setattr(simulator_mod, "simulate_point_from_counts", lambda *a: calls.append(1) or real(*a))
    for _ in range(5):
        with pytest.raises(ResimulationFailed) as err:
            resimulated_point(service, service.sid, 0, vid)
        assert "too stiff" in str(err.value) and f"model version {vid}" in str(err.value)
    assert len(calls) == 1


def test_a_result_is_cached(service, monkeypatch):
    vid = _version(service.store, {"valve2_gain_ratio": 0.9})
    calls = []
    real = simulator_mod.simulate_point_from_counts
    monkeypatch.setattr(simulator_mod, "simulate_point_from_counts", lambda *a: calls.append(1) or real(*a))
    first = resimulated_point(service, service.sid, 0, vid)
    assert resimulated_point(service, service.sid, 0, vid) == first and len(calls) == 1


def test_one_computes_at_a_time_a_few_wait_and_the_rest_are_refused(service, monkeypatch):
    vid = _version(service.store, {"valve2_gain_ratio": 0.9})
    release, entered = threading.Event(), threading.Event()
    running, most = [0], [0]
    lock = threading.Lock()

    def slow(*a):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        entered.set()
        release.wait(30)
        with lock:
            running[0] -= 1
        return {"summary": {}, "curves": {}}

    monkeypatch.setattr(simulator_mod, "simulate_point_from_counts", slow)
    results: dict[int, object] = {}

    def get(i):
        try:
            results[i] = resimulated_point(service, service.sid, i, vid)["model"]["id"]
        except ResimulationBusy as err:
            results[i] = err

    first = threading.Thread(target=get, args=(0,))
    first.start()
    assert entered.wait(30)
    waiting = [threading.Thread(target=get, args=(i,)) for i in (1, 2)]
    for t in waiting:
        t.start()
    wait_until(lambda: conf._QUEUE._value == 0, 30, 0.01, "both waiters queued")
    get(3)  # a fourth at once: refused without waiting
    assert isinstance(results[3], ResimulationBusy) and "one runs at a time" in str(results[3])
    release.set()
    for t in [first, *waiting]:
        t.join(30)
    assert [results[i] for i in (0, 1, 2)] == [vid, vid, vid] and most[0] == 1
