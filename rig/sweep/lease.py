"""The runner's lease on the heartbeat: the PLC heartbeat beats only while the runner's own loop
shows that it is alive.

While a sweep runs, its thread holds the lease and stamps it from its loop, and from inside every
wait (the PLC's run, the export, the model's result, and each bounded step it hands to a thread of
its own: rig.sweep.runner, ``SweepRunner._step``). The heartbeat thread asks ``alive()`` before
each beat: once the last stamp of the holder is older than ``bound_s``, it stops beating, and the
PLC's watchdog zeroes the outputs 500 ms later. A hung runner therefore cannot keep the valves
driven. Stamps from any other thread do not count. With no holder (no sweep running) the lease
does not hold the heartbeat back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

DEFAULT_BOUND_S = 1.5


class Lease:
    def __init__(self, bound_s: float = DEFAULT_BOUND_S, clock: Callable[[], float] = time.monotonic):
        if not bound_s > 0:
            raise ValueError(f"lease bound {bound_s!r} s must be > 0")
        self.bound_s = bound_s
        self._clock = clock
        self._lock = threading.Lock()
        self._holder: int | None = None
        self._stamp = 0.0
        self.expired_count = 0  # how often alive() first answered False for a holder (for the log and tests)
        self._expired = False

    def hold(self) -> None:
        """The calling thread takes the lease (a sweep starts in it) and stamps it."""
        with self._lock:
            self._holder = threading.get_ident()
            self._stamp = self._clock()
            self._expired = False

    def release(self) -> None:
        with self._lock:
            if self._holder == threading.get_ident():
                self._holder = None
                self._expired = False

    def is_holder(self) -> bool:
        return self._holder == threading.get_ident()

    def stamp(self) -> None:
        """From the holder's loop: it is alive. Other threads' stamps do not count."""
        if self._holder == threading.get_ident():
            self._stamp = self._clock()
            if self._expired:
                with self._lock:
                    self._expired = False
                log.warning("the runner is alive again; the heartbeat resumes (the PLC needs a reset)")

    def age_s(self) -> float | None:
        with self._lock:
            return None if self._holder is None else self._clock() - self._stamp

    def alive(self) -> bool:
        """True when no sweep holds the lease, or its holder stamped within ``bound_s``."""
        with self._lock:
            if self._holder is None:
                return True
            age = self._clock() - self._stamp
            if age <= self.bound_s:
                return True
            if not self._expired:
                self._expired = True
                self.expired_count += 1
                log.error("the sweep runner has not shown life for %.2f s (lease %.2f s): the heartbeat stops, "
                          "so the PLC watchdog zeroes the outputs", age, self.bound_s)
            return False
