"""Bound what one client can hold of the HTTP server: connections, file descriptors, time.

uvicorn answers an idle keep-alive connection's silence with a timeout, but a connection that
never completes its request head (no bytes at all, or a slowloris sending one header byte a
second) is held for ever, and every one of them costs a file descriptor. 1100 idle connections
used the whole ``ulimit -n 1024``: ``accept()`` then failed with EMFILE and health and the
e-stop timed out. Here:

- every connection must deliver its whole request head within ``header_timeout_s`` of
  connecting or of its previous response (a total deadline: trickling bytes do not extend it);
  otherwise it is closed;
- at most ``max_connections`` connections are open. One over that closes the connection that
  has waited longest for a request head (an idle or slowloris one), so a new client, the
  e-stop's included, always gets in; connections busy with a request are never closed for it.
  Only if every connection is busy is the newcomer closed;
- the cap stays below the process's open-file limit, less a reserve for the store, the PLC
  link and four bursts of accepts (asyncio accepts up to the listen backlog at once, counts a
  connection only turns later, and closes evicted ones a turn after: ``connection_cap``), so
  ``accept()`` never meets EMFILE; the backlog itself
  shrinks under a small limit; the soft limit is raised to the hard one at start.

- **a reserve the event streams cannot take**: an SSE stream is a connection busy for
  good, never evicted for a newcomer; when every connection was one, a newcomer, the e-stop's
  included, was closed. ``GET /api/events`` is refused (503, ``Retry-After``) once
  ``max_connections - reserve`` streams are open in this process (``stream_reserve``: an eighth of
  the cap, at least 8), so that many connections stay for ``POST /api/estop`` and the other
  short calls. The streams' count is this process's (each API worker has its own cap).

- **no Cookie header reaches h11** (``CookieStrip``): the API authenticates by bearer token alone
  and reads no cookie, but a browser sends the cookies of the host with every request it makes of
  its own accord (the page, its scripts, the event stream), and any page served from 127.0.0.1, on
  any port, can set about 156 KB of them. That head was over ``max_header_bytes``, so h11 answered
  400 before any guard ran, the e-stop's included. The request head's ``Cookie`` lines are dropped
  as the bytes arrive, before h11 buffers them, so the limit counts only the rest of the head.

- **a deadline in every state of a connection**, enforced here, whatever the app does:
  waiting for a request head (``header_timeout_s``, as above); waiting for the rest of a request
  body (``body_timeout_s`` from the end of the head, plus ``BODY_GRACE_S`` so that the body
  guard's own 408 goes first); an answer the client does not read (the transport's write buffer
  stays full for ``SEND_STALL_S``); a connection being closed whose last bytes the client does
  not take (``CLOSE_LINGER_S``). What the app itself takes to answer is its own bound (an event
  stream lasts for as long as its client reads it). A connection waiting for the client's bytes,
  a head's or a body's, is one the cap may close for a newcomer, the longest-waiting first;

- **an answer sent before the request body was read ends the connection** (``Connection:
  close``, and the server closes it): the guards answer 400, 403, 413 and the e-stop without
  reading the body, and h11 then sat in ``SEND_BODY`` for ever. A client that sent one byte of
  its body after the answer cancelled uvicorn's keep-alive timer, which nothing re-armed, and the
  cap never closed such a connection: 1,024 of them locked out every newcomer, the e-stop's and
  health's included.

A cap per source address does not fit: every local client, the dashboard's browser included,
comes from 127.0.0.1, so it would lock out the operator together with the flood.

uvicorn's own ``limit_concurrency`` is not used: it answers *every* request, the e-stop's
included, with 503 once the open connections reach it, which is what an attacker wants.
"""

from __future__ import annotations

import asyncio
import logging
import resource
from collections import OrderedDict
from dataclasses import dataclass

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

BACKLOG = 128  # listen backlog: also the most connections asyncio accepts in one go
FD_RESERVE = 64  # descriptors kept for the store, the PLC link, the simulator, logs, imports
NOFILE_TARGET = 65536  # the soft limit is raised towards this (never above the hard limit)
BODY_GRACE_S = 2.0  # past the body guard's own deadline (its 408 goes first), the connection is closed
SEND_STALL_S = 30.0  # an answer the client reads nothing of for this long is given up
CLOSE_LINGER_S = 5.0  # a closing connection whose last bytes the client does not take is aborted after this


@dataclass(frozen=True)
class ConnectionLimits:
    max_connections: int
    header_timeout_s: float
    keep_alive_timeout_s: float
    body_timeout_s: float = 30.0
    send_stall_s: float = SEND_STALL_S


def raise_open_file_limit(target: int = NOFILE_TARGET) -> int:
    """Raise the soft RLIMIT_NOFILE towards ``target`` (as far as the hard limit allows); returns the soft limit in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = target if hard == resource.RLIM_INFINITY else min(target, hard)
    if soft != resource.RLIM_INFINITY and soft < want:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
        except (ValueError, OSError) as err:
            log.warning("cannot raise the open-file limit from %d to %d: %s", soft, want, err)
    return soft


ACCEPT_BURSTS = 4  # bursts of accepts the cap leaves room for (connection_cap)


def listen_backlog(nofile_soft: int) -> int:
    """The listen backlog: BACKLOG, smaller under a small open-file limit (an eighth of what the reserve leaves)."""
    return max(16, min(BACKLOG, (nofile_soft - FD_RESERVE) // (2 * ACCEPT_BURSTS)))


def connection_cap(wanted: int, nofile_soft: int) -> int:
    """The connection cap in force: ``wanted``, but never so many that accepting runs out of descriptors.

    Room is kept for ``ACCEPT_BURSTS`` bursts of accepts. asyncio accepts up to the backlog at
    once, and an accepted connection reaches the protocol's ``connection_made`` (where it is
    counted and an old one evicted) only about three loop turns later (a task, then two
    ``call_soon``), while every turn may accept another burst; the evicted connections close a turn
    after that. A flood at ``ulimit -n 256`` met EMFILE with room for one burst, and once in twelve
    CI runs with room for two."""
    room = nofile_soft - FD_RESERVE - ACCEPT_BURSTS * listen_backlog(nofile_soft)
    if room < wanted:
        log.warning("open-file limit %d allows only %d HTTP connections (asked for %d); raise `ulimit -n`",
                    nofile_soft, max(room, 8), wanted)
    return max(min(wanted, room), 8)


def stream_reserve(max_connections: int) -> int:
    """Connections that event streams may not take: an eighth of the cap, at least 8 (and at most half)."""
    return min(max(8, max_connections // 8), max_connections // 2)


class StreamBudget:
    """The event streams open in this process, against ``limit`` (None: no limit, as in the tests' stack)."""

    def __init__(self) -> None:
        self.limit: int | None = None
        self.open = 0
        self.refused = 0

    def acquire(self) -> bool:  # on the event loop: no lock needed
        if self.limit is not None and self.open >= self.limit:
            self.refused += 1
            return False
        self.open += 1
        return True

    def release(self) -> None:
        self.open = max(0, self.open - 1)


STREAMS = StreamBudget()


class CookieStrip:
    """A filter over the bytes of one connection that drops the ``Cookie`` lines of each request
    head (and their obsolete folded continuations), passing every other byte through unchanged.

    Lines end at ``\n`` (an ``\r`` before it is part of the line), as h11 splits them; the first
    line of a head (the request line) is never dropped; the head ends at an empty line, after
    which everything passes (the body). ``reset`` starts the next head. A dropped line is never
    buffered, so a cookie header of any length costs no memory."""

    NAME = b"cookie:"

    def __init__(self) -> None:
        self.dropped = 0  # bytes dropped on this connection (all its heads)
        self.reset()

    def reset(self) -> None:
        self.done = False  # the head's empty line has passed: the rest is body
        self._first = True  # the next line is the request line
        self._mode = "start"  # start: the line's first bytes are undecided; keep / drop: to its end
        self._start = b""  # the undecided first bytes of the line (fewer than len(NAME), no newline)
        self._last_dropped = False  # the last header line was a cookie (an obs-fold line continues it)

    def feed(self, data: bytes) -> bytes:
        if self.done:
            return data
        out = bytearray()
        i, n = 0, len(data)
        while i < n:
            if self.done:
                out += data[i:]
                break
            if self._mode != "start":
                j = data.find(b"\n", i)
                end = n if j < 0 else j + 1
                if self._mode == "keep":
                    out += data[i:end]
                else:
                    self.dropped += end - i
                i = end
                if j >= 0:
                    self._mode = "start"
                continue
            take = min(n - i, len(self.NAME) - len(self._start))
            nl = data.find(b"\n", i, i + take)
            if nl >= 0:
                take = nl + 1 - i
            line = self._start + data[i:i + take]
            i += take
            if not line.endswith(b"\n") and len(line) < len(self.NAME):
                self._start = line  # too few bytes yet to tell
                continue
            self._start = b""
            self._decide(line, out)
        return bytes(out)

    def _decide(self, line: bytes, out: bytearray) -> None:
        """``line``: the first bytes of a line, as many as decide what it is (or all of it, newline included)."""
        ended = line.endswith(b"\n")
        if self._first:
            self._first = False
            if line in (b"\n", b"\r\n"):  # no request line: h11 refuses it; pass it on as it is
                self.done = True
        elif line in (b"\n", b"\r\n"):
            self.done = True  # the empty line: the head is complete
        elif line[:1] in (b" ", b"\t"):
            if self._last_dropped:  # obs-fold: the dropped cookie's value goes on
                self.dropped += len(line)
                self._mode = "start" if ended else "drop"
                return
        else:
            self._last_dropped = line[:len(self.NAME)].lower() == self.NAME
            if self._last_dropped:
                self.dropped += len(line)
                self._mode = "start" if ended else "drop"
                return
        out += line
        self._mode = "start" if ended else "keep"


class _Registry:
    """The connections of one server that wait for the client's bytes (a request head or the rest
    of a body), longest-waiting first, and what the guard did."""

    def __init__(self) -> None:
        self.waiting: OrderedDict[GuardedH11Protocol, None] = OrderedDict()
        self.evicted = 0
        self.timed_out = 0  # deadlines that closed a connection, of every state
        self.refused = 0
        self.closed_unread = 0  # answers sent before the request body was read: the connection closed


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline in every state and a connection cap (see the module's doc)."""

    limits: ConnectionLimits
    registry: _Registry

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._timer: asyncio.TimerHandle | None = None
        self._phase: str | None = None
        inner = self.app

        async def app(scope, receive, send):
            async def guarded_send(message):
                if message["type"] != "http.response.start":
                    return await send(message)
                self._answer_starts()
                await send(message)
                self._rearm()
            await inner(scope, receive, guarded_send)

        self.app = app

    def connection_made(self, transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._cookies = CookieStrip()
        if len(self.connections) > self.limits.max_connections:
            victim = next(iter(self.registry.waiting), None)
            if victim is None:  # every connection is busy with a request: the newcomer cannot stay
                self.registry.refused += 1
                transport.abort()
                return
            self.registry.evicted += 1
            victim._drop()
        self._rearm()

    def connection_lost(self, exc) -> None:
        self._disarm()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        strip = self._cookies
        if strip.done and self.conn.their_state is h11.IDLE:  # the previous request is over: a new head
            strip.reset()
        data = strip.feed(data)
        if data:
            super().data_received(data)
        else:  # all of it a cookie: never b"" to h11, which takes that for the end of the connection;
            self._unset_keepalive_if_required()  # but bytes came, as uvicorn's own data_received notes
        self._rearm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._rearm()

    def pause_writing(self) -> None:
        super().pause_writing()
        self._rearm()

    def resume_writing(self) -> None:
        super().resume_writing()
        self._rearm()

    def _answer_starts(self) -> None:
        """An answer is about to be sent. Before the whole request body has arrived (a guard that
        refuses, or the e-stop, never reads it), the answer says ``Connection: close`` and uvicorn
        closes the connection after it: the rest of the body is never waited for."""
        cycle = self.cycle
        if cycle is not None and self.conn.their_state is h11.SEND_BODY and cycle.keep_alive:
            cycle.keep_alive = False
            self.registry.closed_unread += 1
        self._rearm()

    # ---------------------------------------------------------------- the deadlines

    def _state(self) -> tuple[str | None, float, bool]:
        """(phase, its deadline in seconds, whether the cap may close it for a newcomer)."""
        if self.transport is None or self.transport.is_closing():
            return "closing", CLOSE_LINGER_S, False
        if self.flow is not None and self.flow.write_paused:
            return "unread answer", self.limits.send_stall_s, False
        their = self.conn.their_state
        if their is h11.IDLE:
            return "request head", self.limits.header_timeout_s, True
        if their is h11.SEND_BODY:
            if self.cycle is not None and self.cycle.response_started:
                return "answer", self.limits.send_stall_s, False  # sent before the body: it closes once done
            return "request body", self.limits.body_timeout_s + BODY_GRACE_S, True
        return None, 0.0, False  # the app answers: its own bound (an event stream lasts while it is read)

    def _rearm(self) -> None:
        """Start the deadline of the state the connection is now in; a state it stays in keeps its
        first deadline (trickled bytes do not extend it)."""
        phase, timeout, evictable = self._state()
        if phase == self._phase and (self._timer is not None or phase is None):
            return
        self._disarm()
        self._phase = phase
        if phase is None:
            return
        self._timer = self.loop.call_later(timeout, self._deadline_passed)
        if evictable:
            self.registry.waiting[self] = None

    def _disarm(self) -> None:
        timer = getattr(self, "_timer", None)
        if timer is not None:
            timer.cancel()
            self._timer = None
        self._phase = None
        self.registry.waiting.pop(self, None)

    def _deadline_passed(self) -> None:
        self._timer = None
        self.registry.timed_out += 1
        log.debug("HTTP connection closed: its %s took longer than its deadline", self._phase)
        self._drop()

    def _drop(self) -> None:
        """Close at once: ``abort`` frees the descriptor even if the client reads nothing of a pending reply."""
        self._disarm()
        if self.transport is not None:
            self.transport.abort()


def guarded_protocol(limits: ConnectionLimits) -> type[GuardedH11Protocol]:
    """A protocol class for one server (uvicorn instantiates it per connection); it also sets this
    process's event-stream budget (``STREAMS``) to the cap less the reserve."""
    STREAMS.limit = max(1, limits.max_connections - stream_reserve(limits.max_connections))
    return type("GuardedH11Protocol", (GuardedH11Protocol,), {"limits": limits, "registry": _Registry()})


def server_config(app, host: str, port: int, service_settings, **kwargs):
    """The uvicorn Config of the rig service, with the bounds above in force."""
    import uvicorn

    soft = raise_open_file_limit()
    s = service_settings
    limits = ConnectionLimits(connection_cap(s.max_connections, soft), s.header_timeout_s, s.keep_alive_timeout_s,
                              s.body_timeout_s)
    protocol = guarded_protocol(limits)
    config = uvicorn.Config(
        app, host=host, port=port, http=protocol, backlog=listen_backlog(soft),
        timeout_keep_alive=max(1, round(s.keep_alive_timeout_s)),
        h11_max_incomplete_event_size=s.max_header_bytes,
        **{"log_level": "warning", "access_log": False, **kwargs},
    )
    config.connection_limits = limits
    config.connection_registry = protocol.registry
    return config
