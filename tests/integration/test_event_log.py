"""Issue 14: nothing in memory crosses the process boundary. A second API side, built on the same
store and channel (as a second API process would be), shows the same events with the same ids,
the same sweep resource and progress, and can steer the sweep; a client that reconnects to it
with Last-Event-ID gets what it missed from the store's live log."""

from __future__ import annotations

import asyncio

import pytest

from rig.model.params import load_params
from rig.api.channel import RigChannel
from rig.protocol.request import SweepRequest
from rig.api.service import RigService
from rig.sim.testing import wait_until as poll_until
from tests.stack import rig_stack

pytestmark = pytest.mark.timeout(180)


def wait_until(pred, timeout, what):
    return poll_until(pred, timeout, interval=0.02, what=what)


def _replay(service: RigService, after_id: int):
    async def go():
        listener = service.bus.subscribe(after_id)
        try:
            return listener.resync, [(e.id, e.kind) for e in listener.backlog]
        finally:
            service.bus.unsubscribe(listener)

    return asyncio.run(go())


def test_a_second_api_side_sees_the_same_events_resources_and_steers_the_rig(tmp_path):
    with rig_stack(tmp_path) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        second = RigService(st.settings, load_params(), RigChannel(st.channel_dir))
        try:
            def the_end_is_in(service):
                return any(e.kind == "sweep_state" and e.data["sweep_id"] == sid and e.data["state"] == "done"
                           for e in service.bus.since(0))

            wait_until(lambda: the_end_is_in(st.service) and the_end_is_in(second), 10, "both API sides have the end")
            a = [(e.id, e.kind, e.data) for e in st.service.bus.since(0)]
            b = [(e.id, e.kind, e.data) for e in second.bus.since(0)]
            assert a == b and len(a) >= 2 + 2 * 6  # created, states, per point started/runs/done
            kinds = [k for _, k, _ in a]
            assert kinds.count("point_done") == 2 and "sweep_created" in kinds
            # the resource and its progress come from the store: byte for byte the same
            assert second.sweep_json(sid) == st.service.sweep_json(sid)
            progress = second.sweep(sid)["progress"]
            assert (progress["done"], progress["failed"], progress["total"]) == (2, 0, 2)
            # a client of the second side that missed everything after id 3 gets it replayed
            resync, backlog = _replay(second, 3)
            assert resync["lost"] is None and resync["replayed"] == len(a) - 3
            assert backlog == [(i, k) for i, k, _ in a if i > 3]
            # and it steers the one rig: a sweep started there shows on the first side
            sid2 = second.start_sweep(SweepRequest(frequencies_hz=[50], commands_pct=[20], periods=6))
            assert st.wait_state(sid2, {"done"})["id"] == sid2
            assert second.health()["active_sweep"] in (None, sid2)
        finally:
            second.close()
