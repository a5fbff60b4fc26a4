"""The service's events and their fan-out to live listeners (the SSE stream). Their kinds and
payloads are the protocol's (rig.protocol.events, one schema).

Every event is published through ``EventBus.publish``, which checks its payload against the
model of its kind (``rig.protocol.events.checked_payload``), so what the stream carries is what
``/api/events/kinds`` documents and the dashboard subscribes to those kinds, not to a hand-kept list.

Publishers are threads (the sweep runner); listeners are asyncio tasks (one per SSE client).
Each listener has a bounded queue (``QUEUE_LIMIT``): a listener that falls that far behind is
dropped with a ``dropped`` event naming the last id it was given, so that a client that never
reads cannot grow the service's memory. When it reconnects with ``Last-Event-ID`` it first gets
a ``resync`` event: how many kept events are replayed, and which ids (if any) are no longer
kept, so it knows whether to refetch the resources. Every event has a monotonically increasing
id; the last ``history`` events are kept for that replay.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from rig.protocol.events import QUEUE_LIMIT, ControlKind, checked_payload


def sse_control(kind: str, data: dict) -> str:
    """A control event for one listener: no id, so the client's Last-Event-ID stays put."""
    return f"event: {ControlKind(kind).value}\ndata: {json.dumps(data)}\n\n"


@dataclass(frozen=True)
class Event:
    id: int
    kind: str
    data: dict
    ts: float = field(default_factory=time.time)


class Listener:
    """One SSE client: its bounded queue, the backlog it resumes from, and whether it was dropped."""

    def __init__(self, bus: "EventBus", loop: asyncio.AbstractEventLoop, backlog: list[Event], resync: dict | None):
        self.bus = bus
        self.loop = loop
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=QUEUE_LIMIT + 1)  # +1: room for the drop sentinel
        self.backlog = backlog
        self.resync = resync
        self.dropped = False
        self.last_id = backlog[-1].id if backlog else 0
        self.dropped_before: int | None = None
        self.connected_at_id = 0
        self.closed = False  # the server is stopping: the stream ends (``EventBus.close_listeners``)

    def offer(self, ev: Event) -> None:
        """On the listener's loop: queue the event, or drop the listener if it is too far behind."""
        if self.dropped:
            return
        if self.queue.qsize() >= QUEUE_LIMIT:
            self.dropped, self.dropped_before = True, ev.id
            self.bus.unsubscribe(self)
            self.queue.put_nowait(None)
            return
        self.queue.put_nowait(ev)

    async def get(self) -> Event | None:
        """The next event, or None when the listener was dropped (after what it was given)."""
        ev = await self.queue.get()
        if ev is not None:
            self.last_id = ev.id
        return ev

    def dropped_info(self) -> dict:
        return {
            "reason": f"this listener fell {QUEUE_LIMIT} events behind and was dropped; "
                      f"reconnect with Last-Event-ID {self.last_id} to resume",
            "last_id": self.last_id,
            "queue_limit": QUEUE_LIMIT,
        }


class EventBus:
    def __init__(self, history: int = 10_000):
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._history: deque[Event] = deque(maxlen=history)
        self._listeners: set[Listener] = set()
        self.published = 0
        self.dropped_listeners = 0

    def publish(self, kind: str, data: dict) -> Event:
        """The one place events are emitted: the payload is checked against its kind's model."""
        k, payload = checked_payload(kind, data)
        with self._lock:  # the id and the history's order are taken together
            ev = Event(next(self._ids), k.value, payload)
            listeners = self._keep(ev)
        self._offer(ev, listeners)
        return ev

    def since(self, after_id: int = 0) -> list[Event]:
        """The kept events with id > ``after_id``, oldest first."""
        with self._lock:
            return [e for e in self._history if e.id > after_id]

    published_since = since  # for a gap check

    def feed(self, ev: Event) -> None:
        """Fan out an event that was published elsewhere (the rig process) and read from the store's
        live log, with its id from there (``StoreTail``)."""
        with self._lock:
            listeners = self._keep(ev)
        self._offer(ev, listeners)

    def _keep(self, ev: Event) -> list[Listener]:
        """Under the lock: keep the event in the history; the listeners to offer it to."""
        self._history.append(ev)
        self.published += 1
        return list(self._listeners)

    def _offer(self, ev: Event, listeners: list[Listener]) -> None:
        for listener in listeners:
            try:
                listener.loop.call_soon_threadsafe(listener.offer, ev)
            except RuntimeError:  # the listener's loop has closed
                self.unsubscribe(listener)

    def subscribe(self, after_id: int = 0) -> Listener:
        """Register a listener on the running loop, with the backlog after ``after_id`` (when given)."""
        loop = asyncio.get_running_loop()
        with self._lock:
            backlog = [e for e in self._history if e.id > after_id] if after_id else []
            resync = None
            if after_id:
                last = self._history[-1].id if self._history else 0
                oldest = self._history[0].id if self._history else last + 1
                resync = {"after": after_id, "replayed": len(backlog), "last_id": last, "lost": None}
                if after_id > last:
                    resync["note"] = "the service restarted since that id; event ids started again at 1: refetch"
                elif oldest > after_id + 1:
                    resync["lost"] = [after_id + 1, oldest - 1]
                    resync["note"] = "events in 'lost' are no longer kept: refetch the sweeps"
            listener = Listener(self, loop, backlog, resync)
            # the last id at registration: every later event reaches this listener's queue
            listener.connected_at_id = self._history[-1].id if self._history else 0
            self._listeners.add(listener)
        return listener

    def unsubscribe(self, listener: Listener) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.discard(listener)
                if listener.dropped:
                    self.dropped_listeners += 1

    def close_listeners(self) -> int:
        """End every open stream: each listener's ``get`` returns None with ``closed`` set, on its own
        loop. For a stopping server: an SSE stream never ends by itself, so uvicorn's graceful stop
        waited for every dashboard's browser to go away. Returns how many were closed."""
        with self._lock:
            listeners = list(self._listeners)
            self._listeners.clear()
        for listener in listeners:
            listener.closed = True
            try:
                listener.loop.call_soon_threadsafe(listener.queue.put_nowait, None)
            except RuntimeError:  # its loop is closed already: nothing waits on it
                pass
        return len(listeners)

    @property
    def listener_count(self) -> int:
        with self._lock:
            return len(self._listeners)

    @property
    def last_id(self) -> int:
        with self._lock:
            return self._history[-1].id if self._history else 0


# ------------------------------------------------------------------ across the process boundary


class StoreEventLog:
    """The rig process's publisher: every event goes into the store's live log (``Store.append_stream``),
    checked against its kind's model; the API processes tail that log (``StoreTail``).

    If the store refuses the write (disk full, read-only), the event is logged and not published:
    the runner goes on to make the outputs safe and to end the sweep (rig.sweep.unrecorded)."""

    def __init__(self, store):
        self.store = store
        self.published = 0
        self.refused = 0

    def publish(self, kind: str, data: dict) -> Event | None:
        k, payload = checked_payload(kind, data)
        try:
            ev_id, ts = self.store.append_stream(k.value, payload.get("sweep_id"), payload)
        except Exception as err:  # noqa: BLE001 - publishing never stops the safety path
            self.refused += 1
            import logging

            logging.getLogger(__name__).error("event %s not published, the store refused it: %s", k.value, err)
            return None
        self.published += 1
        return Event(ev_id, k.value, payload, ts)


class StoreTail:
    """In an API process: follow the store's live log and feed each new event to the bus's listeners.

    One thread per process, its own read-only connection, polling every ``period_s`` for ids after
    the last one fed. At start it loads the last ``bus`` history's worth, so that a client that
    reconnects after an API restart still gets what it missed."""

    def __init__(self, store, bus: EventBus, period_s: float = 0.02, batch: int = 1000):
        self.store = store
        self.bus = bus
        self.period_s = period_s
        self.batch = batch
        self.error: str | None = None
        self._stop = threading.Event()
        last = store.stream_last_id()
        keep = bus._history.maxlen or 10_000
        self.last_id = max(last - keep, 0)
        self._pull()
        self._thread = threading.Thread(target=self._run, name="event-tail", daemon=True)

    def start(self) -> "StoreTail":
        self._thread.start()
        return self

    def _pull(self) -> int:
        n = 0
        while True:
            rows = self.store.stream_after(self.last_id, self.batch)
            for ev_id, ts, kind, payload in rows:
                self.bus.feed(Event(ev_id, kind, payload, ts))
                self.last_id = ev_id
            n += len(rows)
            if len(rows) < self.batch:
                return n

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self._pull()
                self.error = None
            except Exception as err:  # noqa: BLE001 - the stream pauses; health shows why
                self.error = str(err)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2)
