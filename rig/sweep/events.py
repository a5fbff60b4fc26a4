"""Fan-out of service events to any number of live listeners (the SSE stream).

Publishers are threads (the sweep runner); listeners are asyncio tasks (one
per SSE client). Each listener has its own unbounded queue, so a slow reader
delays only itself and no event is dropped. Every event has a monotonically
increasing id; the last ``history`` events are kept so a reconnecting client
can resume from ``Last-Event-ID`` without a gap.
"""

from __future__ import annotations

import asyncio
import itertools
import threading
import time
from collections import deque
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Event:
    id: int
    kind: str
    data: dict
    ts: float = field(default_factory=time.time)


class EventBus:
    def __init__(self, history: int = 10_000):
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._history: deque[Event] = deque(maxlen=history)
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = set()
        self.published = 0

    def publish(self, kind: str, data: dict) -> Event:
        with self._lock:
            ev = Event(next(self._ids), kind, data)
            self._history.append(ev)
            self.published += 1
            listeners = list(self._listeners)
        for loop, queue in listeners:
            try:
                loop.call_soon_threadsafe(queue.put_nowait, ev)
            except RuntimeError:  # the listener's loop has closed
                self._discard(loop, queue)
        return ev

    def _discard(self, loop, queue) -> None:
        with self._lock:
            self._listeners.discard((loop, queue))

    def since(self, after_id: int = 0) -> list[Event]:
        """The kept events with id > ``after_id``, oldest first."""
        with self._lock:
            return [e for e in self._history if e.id > after_id]

    def subscribe(self, after_id: int = 0) -> tuple[asyncio.Queue, list[Event]]:
        """Register a listener on the running loop; returns its queue and the backlog after ``after_id``."""
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue = asyncio.Queue()
        with self._lock:
            backlog = [e for e in self._history if e.id > after_id] if after_id else []
            self._listeners.add((loop, queue))
        return queue, backlog

    def unsubscribe(self, queue: asyncio.Queue) -> None:
        with self._lock:
            self._listeners = {(lp, q) for lp, q in self._listeners if q is not queue}

    def published_since(self, after_id: int = 0) -> list[Event]:
        """The kept events with an id above ``after_id``, oldest first (for a gap check)."""
        with self._lock:
            return [e for e in self._history if e.id > after_id]

    @property
    def listener_count(self) -> int:
        with self._lock:
            return len(self._listeners)

    @property
    def last_id(self) -> int:
        with self._lock:
            return self._history[-1].id if self._history else 0
