"""The operator's presence: a black-channel heartbeat from the operator to the rig process.

No network path can promise that an e-stop message gets through (a flood, pinned connections, a
starved CPU). So while an *attended* sweep runs, the rig process requires a fresh, valid
"operator present" message within ``timeout_s`` of the last one, on the same path as the e-stop
(``POST /presence`` on the e-stop listener, rig.sweep.estop_http). When it stops hearing one, it
e-stops the rig as a press would: outputs to 0 V, latched, a person's reset to go on. Whatever
blocks the e-stop's path then stops the rig instead of leaving it running.

A message is valid when it carries the token (checked by the listener) and a nonce that this
object issued in its answer to the previous message, at most ``timeout_s`` ago, and has not
been used since: a replayed message (its nonce used) and a stale one (a message that waited in
a queue longer than the bound) keep nothing running. A message without a nonce starts a chain:
its answer carries a nonce, and it counts for nothing itself. Several chains (several
dashboards) may run at once; any valid message from any of them counts.

``leave`` ends a chain on purpose: a dashboard whose tab is hidden sends it (browsers throttle a
hidden tab's timers, so a hidden dashboard is no operator). It refreshes nothing; if no other
chain goes on, the run stops at the bound with that reason.

Two things stop the rig when the presence lapses, so that neither alone is trusted:
- a monitor thread calls ``on_lapse(reason)`` (the rig process's e-stop) once per armed sweep;
- ``alive()`` is one of the heartbeat's gates (with the runner's lease): no beat while the
  presence has lapsed, so the PLC's watchdog zeroes the outputs even if the e-stop's write fails.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

log = logging.getLogger(__name__)

DEFAULT_TIMEOUT_S = 1.0
MAX_CHAINS = 64  # outstanding nonces kept (each open dashboard holds one); the oldest is dropped first
POLL_S = 0.05  # the monitor's period: the rig stops within timeout_s + POLL_S of the last valid message
LEAVE_REASONS = ("hidden", "closed")  # what a dashboard may say when it ends its chain


class Presence:
    def __init__(self, timeout_s: float = DEFAULT_TIMEOUT_S, on_lapse: Callable[[int, str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, poll_s: float = POLL_S, monitor: bool = True):
        if not timeout_s > 0:
            raise ValueError(f"presence timeout {timeout_s!r} s must be > 0")
        self.timeout_s = float(timeout_s)
        self.on_lapse = on_lapse
        self._clock = clock
        self._poll_s = poll_s
        self._monitored = monitor  # False: the owner calls check() itself (a test on a fake clock)
        self._lock = threading.Lock()
        self._nonces: OrderedDict[str, float] = OrderedDict()  # nonce -> when it was issued
        self._used: OrderedDict[str, str] = OrderedDict()  # nonces used or expired lately -> "replayed"/"stale"
        self._armed: int | None = None  # the attended sweep whose run needs the operator
        self._last = 0.0  # the last valid message (or the arming)
        self._last_from = ""
        self._left: str | None = None  # the last chain ended on purpose, and why
        self._fired: int | None = None  # the sweep whose lapse was reported
        self.lapses = 0
        self.counted = 0
        self.refused = {"replayed": 0, "stale": 0, "unknown": 0}
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ the sweep's side

    def arm(self, sweep_id: int, source: str = "the start request") -> None:
        """An attended sweep starts: the operator is present now (the start itself counts). The
        monitor thread runs while a sweep is armed."""
        with self._lock:
            self._armed = sweep_id
            self._last = self._clock()
            self._last_from = source
            self._left = None
            self._fired = None
            if self._monitored and (self._thread is None or not self._thread.is_alive()):
                self._thread = threading.Thread(target=self._monitor, name="rig-presence", daemon=True)
                self._thread.start()

    def disarm(self, sweep_id: int | None = None) -> None:
        """The sweep ended (or ``None``: whatever is armed)."""
        with self._lock:
            if sweep_id is None or self._armed == sweep_id:
                self._armed = None

    def alive(self) -> bool:
        """The heartbeat's gate: True unless an attended sweep's presence has lapsed."""
        with self._lock:
            return self._armed is None or self._clock() - self._last <= self.timeout_s

    def lapse_reason(self) -> str | None:
        """Why the armed sweep must stop, or None while its operator is present."""
        with self._lock:
            return self._lapse_reason_locked(self._clock())

    def _lapse_reason_locked(self, now: float) -> str | None:
        if self._armed is None:
            return None
        age = now - self._last
        if age <= self.timeout_s:
            return None
        why = f"operator presence lost: no valid presence message for {age:.2f} s (bound {self.timeout_s:g} s)"
        if self._left is not None:
            why += f"; {self._left}"
        return why + "; the rig is e-stopped, a person's reset clears it"

    # ------------------------------------------------------------ the messages

    def _issue_locked(self, now: float) -> str:
        nonce = secrets.token_urlsafe(16)
        self._nonces[nonce] = now
        while len(self._nonces) > MAX_CHAINS:
            self._nonces.popitem(last=False)
        return nonce

    def _remember_locked(self, nonce: str, kind: str) -> None:
        self._used[nonce] = kind
        while len(self._used) > 4 * MAX_CHAINS:
            self._used.popitem(last=False)

    def message(self, nonce: str | None, leave: str | None = None) -> tuple[int, dict]:
        """One presence message that passed the token check: (HTTP status, answer).

        200 with ``counted`` true: it refreshed the armed sweep's presence (or none is armed);
        200 with ``counted`` false: a chain's start (no nonce); 409: replayed, stale or unknown,
        with a fresh ``next`` to go on from. ``leave`` (with a valid nonce) ends the chain."""
        if leave is not None and leave not in LEAVE_REASONS:
            return 400, {"detail": f"leave={leave[:40]!r}: say one of {', '.join(LEAVE_REASONS)}"}
        with self._lock:
            now = self._clock()
            issued = self._nonces.pop(nonce, None) if nonce else None
            for old, t in list(self._nonces.items()):  # the expired ones go (they are the oldest)
                if now - t <= self.timeout_s:
                    break
                del self._nonces[old]
                self._remember_locked(old, "stale")
            answer: dict = {"armed_sweep": self._armed, "timeout_s": self.timeout_s}
            if not nonce:
                return 200, {**answer, "counted": False, "next": self._issue_locked(now),
                             "detail": "a chain starts: send the next message with nonce=<next>"}
            if issued is not None and now - issued > self.timeout_s:
                self._remember_locked(nonce, "stale")
                issued = None
            if issued is None:
                kind = self._used.get(nonce, "unknown")
                self.refused[kind] += 1
                details = {
                    "replayed": "this nonce was used already: a presence message counts once",
                    "stale": f"this message's nonce was issued more than {self.timeout_s:g} s ago: a presence "
                             "message must arrive within the bound of its nonce",
                    "unknown": "this nonce was never issued here (or is long gone)"}
                return 409, {**answer, "counted": False, "next": self._issue_locked(now), "refused": kind,
                             "detail": details[kind]}
            self._remember_locked(nonce, "replayed")
            if leave is not None:
                self._left = f"the last operator's dashboard said it was {leave}"
                return 200, {**answer, "counted": False, "left": leave}
            if self._armed is not None and self._lapse_reason_locked(now) is not None:
                # too late: the run is being stopped; a late message brings nothing back
                return 409, {**answer, "counted": False, "next": self._issue_locked(now), "refused": "lapsed",
                             "detail": "the presence had lapsed before this message: the rig is e-stopped"}
            self._last = now
            self._last_from = "a presence message"
            self._left = None
            self.counted += 1
            return 200, {**answer, "counted": True, "next": self._issue_locked(now)}

    # ------------------------------------------------------------ the monitor

    def check(self) -> None:
        """One look of the monitor: report a lapse of the armed sweep once."""
        with self._lock:
            reason = self._lapse_reason_locked(self._clock())
            sid = self._armed
            if reason is None or sid is None or self._fired == sid:
                return
            self._fired = sid
            self.lapses += 1
        log.error("sweep %s: %s", sid, reason)
        if self.on_lapse is not None:
            self.on_lapse(sid, reason)

    def _monitor(self) -> None:
        while not self._closed.wait(self._poll_s):
            with self._lock:
                if self._armed is None:  # the sweep ended: the next arm starts the monitor again
                    self._thread = None
                    return
            try:
                self.check()
            except Exception:  # noqa: BLE001 - the heartbeat's gate still holds
                log.exception("the presence monitor failed to stop the rig; the heartbeat's gate stops it")

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(2)

    def info(self) -> dict:
        with self._lock:
            armed = self._armed
            age = None if armed is None else round(self._clock() - self._last, 3)
            return {"armed_sweep": armed, "age_s": age, "timeout_s": self.timeout_s, "last_from": self._last_from,
                    "left": self._left, "counted": self.counted, "refused": dict(self.refused),
                    "lapses": self.lapses, "chains": len(self._nonces)}
