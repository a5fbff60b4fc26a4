"""The event schema and the bounded fan-out (issue 14 "one event schema", issue 15.10)."""

import asyncio

import pytest
from pydantic import ValidationError

from rig.protocol.events import QUEUE_LIMIT, EventKind, event_catalogue
from rig.sweep.events import EventBus


def _point_started(i):
    return {"sweep_id": 1, "index": i, "frequency_hz": 50.0, "command_pct": 60.0}


def test_publish_refuses_an_unknown_kind_and_a_payload_that_is_not_its_kinds():
    bus = EventBus()
    with pytest.raises(ValueError, match="not_a_kind"):
        bus.publish("not_a_kind", {})
    with pytest.raises(ValidationError, match="index"):
        bus.publish("point_started", {"sweep_id": 1, "frequency_hz": 50.0, "command_pct": 60.0})
    with pytest.raises(ValidationError, match="state"):
        bus.publish("sweep_state", {"sweep_id": 1, "state": "exploded", "reason": None})
    assert bus.published == 0 and bus.last_id == 0


def test_the_catalogue_lists_every_kind_with_its_payload_schema():
    cat = event_catalogue()
    assert cat["kinds"] == [k.value for k in EventKind]
    assert set(cat["payloads"]) == set(cat["kinds"])
    assert "index" in cat["payloads"]["point_done"]["required"]
    assert set(cat["control"]) == {"resync", "dropped"}


def test_a_listener_that_does_not_read_is_dropped_after_the_limit_and_resyncs_on_return():
    async def main():
        bus = EventBus()
        slow = bus.subscribe()
        for i in range(QUEUE_LIMIT + 50):
            bus.publish("point_started", _point_started(i))
        await asyncio.sleep(0)  # let the loop run the queued deliveries
        for _ in range(5):
            await asyncio.sleep(0)
        assert slow.queue.qsize() == QUEUE_LIMIT + 1  # bounded: the limit and the drop mark, no more
        got = [await slow.get() for _ in range(QUEUE_LIMIT + 1)]
        assert [e.id for e in got[:-1]] == list(range(1, QUEUE_LIMIT + 1)) and got[-1] is None
        info = slow.dropped_info()
        assert info["last_id"] == QUEUE_LIMIT and f"Last-Event-ID {QUEUE_LIMIT}" in info["reason"]
        assert bus.listener_count == 0 and bus.dropped_listeners == 1
        back = bus.subscribe(after_id=info["last_id"])
        assert [e.id for e in back.backlog] == list(range(QUEUE_LIMIT + 1, QUEUE_LIMIT + 51))
        assert back.resync == {"after": QUEUE_LIMIT, "replayed": 50, "last_id": QUEUE_LIMIT + 50, "lost": None}

    asyncio.run(main())


def test_resync_names_the_events_no_longer_kept():
    async def main():
        bus = EventBus(history=10)
        for i in range(30):
            bus.publish("point_started", _point_started(i))
        back = bus.subscribe(after_id=5)
        assert back.resync["lost"] == [6, 20] and back.resync["replayed"] == 10
        newer = bus.subscribe(after_id=100)  # an id from before a restart of the service
        assert "restarted" in newer.resync["note"] and newer.backlog == []

    asyncio.run(main())
