"""The emulated CPU's clock: the monotonic clock less the time this process itself stood still.

A CPU 314 never stops between two of its 1 ms cycles; the emulator is a Python thread, and its
process can stand still: a full pass of the garbage collector or a compiled call that keeps the
interpreter lock, or a machine so loaded that the process gets no CPU. While it stands still,
every thread in it stands still with it, the host's heartbeat thread as well when the host runs
in the same process (the test stack), and the heartbeat write waits in a socket buffer. Counting
that time as heartbeat silence would trip the watchdog on the emulator's own stall, not on the
host's. So TIME_TCK (the watchdog's clock, rig.sim.emulator.EmulatedPlc.tick) runs on this clock.

A monitor thread sleeps ``period_s`` at a time; when it wakes more than ``allowance_s`` late, the
process stood still, and the clock is held for the excess. Between the monitor's wake-ups the
clock is held as soon as the wait exceeds the allowance, so it never counts a stall that the
monitor has not yet seen, and it never runs backwards. A host whose heartbeat stops while the
emulator runs (a pulled cable, a hung runner, a dead rig process) is timed as before: the monitor
wakes on time, nothing is held, and the watchdog trips 500 ms after the last beat.
"""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger(__name__)

PERIOD_S = 0.01
ALLOWANCE_S = 0.05  # 50 cycles of a CPU 314: well beyond any wake-up jitter of a sleeping thread
REPORT_S = 0.2  # stalls this long are logged


class StallClock:
    """``now()``: seconds, monotonic, not counting the process's own stalls beyond ``allowance_s``."""

    def __init__(self, period_s: float = PERIOD_S, allowance_s: float = ALLOWANCE_S, name: str = "emulator",
                 time_source=time.monotonic):
        if not (0 < period_s < allowance_s):
            raise ValueError(f"period_s {period_s!r} must be positive and below allowance_s {allowance_s!r}")
        self.period_s = float(period_s)
        self.allowance_s = float(allowance_s)
        self.name = name
        self._time = time_source
        # (the monitor's last wake-up, the stall time held so far): replaced as one tuple, read lock-free
        self._state = (self._time(), 0.0)
        self.stalls = 0  # how many stalls were held
        self.longest_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._watching = False

    def start(self, thread: bool = True) -> "StallClock":
        """Start watching. ``thread=False``: no monitor thread; the caller calls ``observe()`` itself."""
        if not self._watching:
            self._stop.clear()
            self._state = (self._time(), self._state[1])
            self._watching = True
            if thread:
                self._thread = threading.Thread(target=self._watch, name=f"{self.name}-stall-clock", daemon=True)
                self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        self._watching = False

    @property
    def held_s(self) -> float:
        """The stall time held so far."""
        return self._state[1]

    def now(self) -> float:
        # The state first, then the time: the time is then never older than the state's wake-up.
        # (The other order ran the clock backwards when the monitor booked a stall between the
        # two reads: the reading paired a time before the wake-up with the stall it ended.)
        last, held = self._state
        mono = self._time()
        if not self._watching:
            return mono - held
        return mono - held - max(0.0, mono - last - self.allowance_s)

    def observe(self, woke: float) -> None:
        """The monitor woke at ``woke``: book the stall since its last wake-up, if there was one."""
        last, held = self._state
        excess = woke - last - self.allowance_s
        if excess > 0:
            self._state = (woke, held + excess)
            self.stalls += 1
            self.longest_s = max(self.longest_s, woke - last)
            if woke - last >= REPORT_S:
                log.info("%s: this process stood still for %.0f ms; the emulated clock held %.0f ms of it",
                         self.name, (woke - last) * 1e3, excess * 1e3)
        else:
            self._state = (woke, held)

    def _watch(self) -> None:
        while not self._stop.wait(self.period_s):
            self.observe(self._time())
