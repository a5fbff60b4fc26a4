"""The e-stop's own HTTP listener, in the rig process: ``POST /estop`` on ``[service] estop_port``.

The API process's event loop serves a crowd of readers; an e-stop sent to ``/api/estop`` waits
behind whatever that loop is doing. This listener is a thread of the rig process (which serves
no reads) with a socket of its own: nothing but e-stops and their CORS preflights ever queue
there, and the PLC's e-stop word is written on this thread as soon as a request's head has
arrived and passed the checks.

- **Auth**: ``Authorization: Bearer <token>``, the API's token. The token lives in the API
  process; the rig process holds only its (salted) SHA-256 and its expiry (``wire.EstopAuth``, sent over
  the channel at start, after every ``POST /api/token/rotate``, and in the configuration line of
  a restarted rig process). Under ``rig serve`` both come from the service's token record in the
  channel directory instead (rig.auth.token_record), which every API worker rotates and checks
  too. No token shared yet: 503, use ``/api/estop``.
- **Browsers**: a request with an ``Origin`` that is not the dashboard's (the API's allowed
  hosts) is refused; the dashboard's origin gets CORS headers for this one path (a preflight
  ``OPTIONS`` is answered with ``Access-Control-Allow-*``, cached 10 min).
- **Bounds**: one thread, non-blocking sockets (``selectors``): a slow client cannot hold the
  others. A head must arrive within ``HEAD_TIMEOUT_S`` and fit in ``MAX_HEAD_BYTES``; at most
  ``MAX_CONNECTIONS`` are open. Every answer closes its connection. The body is never read.
- **A complete request is always served**: every open connection is an unfinished
  head (an answer closes its connection at once), and at the cap the *oldest* of them is closed
  to make room, never the newcomer; but none before it has had ``EVICT_GRACE_S`` to send its
  head: while the oldest is younger, newcomers wait in the kernel's backlog (accepting pauses).
  Each turn of the loop reads the open connections before it accepts, accepts at most
  ``ACCEPTS_PER_TURN``, and reads a connection as soon as it is accepted. So however many
  unfinished heads others keep open (and reopen), a client whose whole head arrives within
  ``EVICT_GRACE_S`` of its connection being accepted is served.
- **Nothing ends it**: an exception while serving one connection closes that
  connection (500) and nothing else; one that escapes the loop ends the serving thread, which a
  supervisor thread restarts at once (``restarts``, ``last_crash`` in health).
- **The port**: under ``rig serve`` the API process binds it once and hands the
  socket to each rig process it starts (``inherited``), so a SIGKILLed rig process does not free
  the port for another user to squat. A port it must bind itself and cannot (taken by another
  program) is retried every ``BIND_RETRY_S`` for as long as the process runs; meanwhile health's
  ``estop_listener.error`` says the port is taken, and the dashboard sends its token nowhere.
- **Parsing**: the request head is parsed by h11 (the HTTP/1.1 parser uvicorn uses for the
  API), not by hand: a malformed head is a 400 naming h11's reason, and an ``Authorization`` or
  ``Origin`` sent twice is refused as ambiguous rather than one of them picked.
- A PLC write the client refused because both links were busy is tried again (3 tries in all).
- After the answer is sent, ``after(result)`` (the e-stop's event in the store) runs on a
  thread of its own, so a store write never delays the next e-stop.

``/api/estop`` stays as it was: no token, answered by the API's outermost guard.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import selectors
import socket
import threading
import time
import urllib.parse
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import h11

from rig.auth.origins import origin_allowed, origin_malformed
from rig.protocol.errors import ErrorKind, http_status
from rig.protocol import wire
from rig.auth.listener import ListenerAuth

log = logging.getLogger(__name__)

PATH = "/estop"
PRESENCE_PATH = "/presence"  # the operator's presence (rig.sweep.presence): the e-stop's own path, its own bound
HEAD_TIMEOUT_S = 1.0
MAX_HEAD_BYTES = 8192
MAX_CONNECTIONS = 64
ACCEPTS_PER_TURN = MAX_CONNECTIONS // 2  # then the connections already open are read again
EVICT_GRACE_S = 0.25  # a connection is never closed for a newcomer before it had this long to send its head
BIND_RETRY_S = 0.25
RESTART_DELAY_S = 0.05
PREFLIGHT_MAX_AGE_S = 600
ACT_TRIES = 3  # the PLC e-stop write, when the client found both links busy
REASONS = {200: "OK", 204: "No Content", 400: "Bad Request", 401: "Unauthorized", 403: "Forbidden",
           404: "Not Found", 405: "Method Not Allowed", 409: "Conflict", 500: "Internal Server Error", 503: "Service Unavailable"}


def _head_size(request: h11.Request) -> int:
    """The bytes of a request head as sent (near enough: the request line and each header line)."""
    return len(request.method) + len(request.target) + 12 + sum(len(k) + len(v) + 4 for k, v in request.headers)


class _Conn:
    __slots__ = ("sock", "http", "deadline")

    def __init__(self, sock: socket.socket, deadline: float):
        self.sock, self.deadline = sock, deadline
        self.http = h11.Connection(h11.SERVER, max_incomplete_event_size=MAX_HEAD_BYTES)


def bind_listening(host: str, port: int) -> socket.socket:
    """The listener's socket, bound and listening, non-blocking (OSError when it cannot be)."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(128)
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock


class EstopListener:
    """``act()`` writes the PLC's e-stop and returns an ``EstopResult``; ``after(result)`` runs later.
    ``inherited``: a listening socket bound by the process that started this one (rig serve's
    supervisor), used instead of binding ``host:port``."""

    def __init__(self, host: str, port: int, act: Callable[[], wire.EstopResult],
                 after: Callable[[wire.EstopResult], None], allowed_hosts: frozenset[str],
                 inherited: socket.socket | None = None,
                 presence: Callable[[str | None, str | None], tuple[int, dict]] | None = None):
        self.host, self.requested_port = host, port
        self._act, self._after = act, after
        self._presence = presence
        self.allowed_hosts = allowed_hosts
        self.auth = ListenerAuth()
        self.port: int | None = None
        self.error: str | None = None
        self.served = 0
        self.evicted = 0  # unfinished heads closed to make room (the oldest first)
        self.restarts = 0  # serving threads the supervisor restarted
        self.last_crash: str | None = None
        self.bind_tries = 0
        self._closed = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._after_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="estop-after")
        self._conns: dict[socket.socket, _Conn] = {}
        self._paused_until: float | None = None  # accepting paused: the cap is full of young connections
        self._sock: socket.socket | None = None
        if inherited is not None:
            inherited.setblocking(False)
            self._sock = inherited
            self.port = inherited.getsockname()[1]
        else:
            self._bind()
        self._supervisor = threading.Thread(target=self._supervise, name="rig-estop-http-supervisor", daemon=True)
        self._thread: threading.Thread | None = None

    def _bind(self) -> bool:
        self.bind_tries += 1
        try:
            sock = bind_listening(self.host, self.requested_port)
        except OSError as err:  # the rig process still runs: /api/estop and the watchdog remain
            taken = err.errno == errno.EADDRINUSE
            why = ("is taken by another program (it may be a local user's, posing as the e-stop); "
                   if taken else f"cannot be bound ({err.strerror or err}); ")
            error = (f"the e-stop port {self.host}:{self.requested_port} {why}the listener retries every "
                     f"{BIND_RETRY_S:g} s (tried {self.bind_tries} times); use POST /api/estop meanwhile")
            if self.error is None or self.bind_tries in (2, 10) or self.bind_tries % 240 == 0:
                log.error("%s", error)
            self.error = error
            return False
        self._sock = sock
        self.port = sock.getsockname()[1]
        if self.bind_tries > 1:
            log.warning("the e-stop listener got its port %s after %d tries", self.port, self.bind_tries)
        self.error = None
        return True

    def start(self) -> "EstopListener":
        self._supervisor.start()
        return self

    def info(self) -> dict:
        return {"port": self.port, "path": PATH, "error": self.error, "restarts": self.restarts,
                "last_crash": self.last_crash, "evicted": self.evicted}

    # ------------------------------------------------------------ the supervisor

    def _supervise(self) -> None:
        """Bind (retrying while the port is taken), then keep a serving thread running."""
        while self._sock is None:
            if self._closed.wait(BIND_RETRY_S):
                return
            self._bind()
        self._sel.register(self._sock, selectors.EVENT_READ, None)
        while not self._closed.is_set():
            self._thread = threading.Thread(target=self._serve_forever, name="rig-estop-http", daemon=True)
            self._thread.start()
            self._thread.join()
            if self._closed.is_set():
                return
            self.restarts += 1
            for c in list(self._conns.values()):  # whatever the dead thread held
                self._drop(self._conns, c)
            if self._paused_until is not None:  # it had paused accepting
                self._paused_until = None
                self._sel.register(self._sock, selectors.EVENT_READ, None)
            self.error = None
            log.error("the e-stop listener's thread ended (%s); restarted (%d restarts)", self.last_crash, self.restarts)
            self._closed.wait(RESTART_DELAY_S)

    def _serve_forever(self) -> None:
        try:
            self._loop()
        except BaseException as err:  # noqa: BLE001 - the supervisor restarts the thread
            self.last_crash = f"{type(err).__name__}: {err}"[:300]
            self.error = f"the listener's thread failed ({self.last_crash}); restarting"
            log.exception("the e-stop listener's thread failed")

    # ------------------------------------------------------------ the loop

    def _loop(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -10)
        except (OSError, AttributeError):
            pass  # needs CAP_SYS_NICE; the thread still has no queue before it
        conns = self._conns
        while not self._closed.is_set():
            now = time.monotonic()
            timeout = min((c.deadline for c in conns.values()), default=now + 0.5) - now
            if self._paused_until is not None:
                timeout = min(timeout, self._paused_until - now)
            ready = self._sel.select(max(0.0, min(timeout, 0.5)))
            # the connections already open first, then the newcomers
            for key, _ in sorted(ready, key=lambda kv: kv[0].data is None):
                if key.data is None:
                    self._accept(conns)
                elif key.data.sock in conns:
                    self._read_safely(conns, key.data)
            now = time.monotonic()
            for c in [c for c in conns.values() if c.deadline <= now]:
                self._finish(conns, c, 400, {"detail": f"the request head did not arrive within {HEAD_TIMEOUT_S:g} s"})
            if self._paused_until is not None and (now >= self._paused_until or len(conns) < MAX_CONNECTIONS):
                self._paused_until = None
                assert self._sock is not None
                self._sel.register(self._sock, selectors.EVENT_READ, None)

    def _accept(self, conns: dict) -> None:
        assert self._sock is not None
        for _ in range(ACCEPTS_PER_TURN):
            if len(conns) >= MAX_CONNECTIONS:
                # every open connection is an unfinished head: close the oldest, so a newcomer
                # with a whole request always gets in (the cap used to refuse the newcomer); but
                # only once it has had EVICT_GRACE_S: until then the newcomers wait in the backlog
                grace_end = next(iter(conns.values())).deadline - HEAD_TIMEOUT_S + EVICT_GRACE_S
                if time.monotonic() < grace_end:
                    self._paused_until = grace_end
                    self._sel.unregister(self._sock)
                    return
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                if self._closed.is_set():
                    return
                continue
            if len(conns) >= MAX_CONNECTIONS:  # someone was waiting: now the oldest makes room
                self.evicted += 1
                self._drop(conns, next(iter(conns.values())))
            sock.setblocking(False)
            c = _Conn(sock, time.monotonic() + HEAD_TIMEOUT_S)
            conns[sock] = c
            self._sel.register(sock, selectors.EVENT_READ, c)
            self._read_safely(conns, c)  # a head already here is served at once

    def _read_safely(self, conns: dict, c: _Conn) -> None:
        """One connection's turn; whatever it raises ends that connection only."""
        try:
            self._read(conns, c)
        except Exception as err:  # noqa: BLE001 - no input may end the listener
            log.exception("e-stop listener: a request failed")
            if c.sock in conns:
                self._finish(conns, c, 500, {"detail": f"the listener failed on this request ({type(err).__name__}); "
                                                       "try again or use POST /api/estop"})

    def _read(self, conns: dict, c: _Conn) -> None:
        try:
            chunk = c.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return  # nothing yet
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(conns, c)
            return
        try:
            c.http.receive_data(chunk)
            event = c.http.next_event()
        except h11.RemoteProtocolError as err:
            return self._finish(conns, c, 400, {"detail": f"not a valid HTTP/1.x request head: {err}"})
        if isinstance(event, h11.Request) and _head_size(event) > MAX_HEAD_BYTES:
            # h11 bounds a head still incomplete (max_incomplete_event_size); one that arrived whole is measured here
            return self._finish(conns, c, 400, {"detail": f"the request head is longer than {MAX_HEAD_BYTES} bytes"})
        if isinstance(event, h11.Request):
            self._serve(conns, c, event)
        elif event is not h11.NEED_DATA:  # the client closed before a whole head
            self._drop(conns, c)

    def _serve(self, conns: dict, c: _Conn, request: h11.Request) -> None:
        method, target = request.method.decode("ascii"), request.target.decode("latin-1")
        headers: dict[str, str] = {}
        for name, value in request.headers:  # h11 gives the names in lower case
            key = name.decode("ascii")
            if key in headers and key in ("authorization", "origin"):
                return self._finish(conns, c, 400, {"detail": f"the {key.title()} header is sent twice"})
            headers[key] = value.decode("latin-1")
        origin = headers.get("origin")
        cors: list[tuple[str, str]] = []
        malformed = origin_malformed(origin) if origin is not None else None
        if malformed is not None:
            return self._finish(conns, c, 400, {"detail": f"{malformed}; send a valid Origin or none"})
        if origin is not None:
            if not origin_allowed(origin, self.allowed_hosts):
                log.warning("e-stop listener: refused a page of the foreign origin %r", origin[:100])
                return self._finish(conns, c, 403, {"detail": "a page of another site may not e-stop the rig"})
            cors = [("Access-Control-Allow-Origin", origin), ("Vary", "Origin")]
        path, _, query = target.partition("?")
        if path not in (PATH, PRESENCE_PATH) or (path == PRESENCE_PATH and self._presence is None):
            return self._finish(conns, c, 404, {"detail": f"this listener serves POST {PATH} and POST {PRESENCE_PATH} only"},
                                cors)
        if method == "OPTIONS":  # the dashboard's CORS preflight (it sends Authorization)
            return self._finish(conns, c, 204, None, cors + [
                ("Access-Control-Allow-Methods", "POST"), ("Access-Control-Allow-Headers", "Authorization"),
                ("Access-Control-Max-Age", str(PREFLIGHT_MAX_AGE_S))])
        if method != "POST":
            return self._finish(conns, c, 405, {"detail": f"POST {path}"}, cors + [("Allow", "POST, OPTIONS")])
        refused = self.auth.check(headers.get("authorization"))
        if refused is not None:
            return self._finish(conns, c, refused[0], {"detail": refused[1]}, cors)
        if path == PRESENCE_PATH:
            assert self._presence is not None
            try:
                q = urllib.parse.parse_qs(query, max_num_fields=4)
            except ValueError:
                return self._finish(conns, c, 400, {"detail": "POST /presence takes nonce= and leave= only"}, cors)
            status, body = self._presence(q.get("nonce", [None])[0], q.get("leave", [None])[0])
            return self._finish(conns, c, status, body, cors)
        try:
            result = self._act_with_retries()
        except Exception as err:  # noqa: BLE001 - the caller must learn that it failed
            log.exception("e-stop (listener) failed")
            e = wire.wire_error(err)
            # an unreachable PLC has the table's status (rig.protocol.errors); any other failure of the e-stop is ours
            status = http_status(e.kind) if e.kind == ErrorKind.unreachable else 500
            return self._finish(conns, c, status, {
                "detail": f"the e-stop failed ({e.message}); the PLC watchdog zeroes the outputs within 500 ms "
                          "of a silent rig process", "error": e.type}, cors)
        self.served += 1
        self._finish(conns, c, 200, result.model_dump(mode="json"), cors)
        self._after_pool.submit(self._after_safely, result)

    def _act_with_retries(self) -> wire.EstopResult:
        """The PLC client gives an e-stop 5 ms to get a link that another call holds (the
        heartbeat's, a status read's); on a starved machine both can be held longer. A refused
        write is tried again, ``ACT_TRIES`` times in all, at once: each try is bounded by the
        client (lock wait + socket budget), and a failed one has stopped the heartbeat already,
        so the watchdog zeroes the outputs whatever happens here."""
        from rig.plc.errors import PlcConnectionError

        for attempt in range(ACT_TRIES):
            try:
                return self._act()
            except PlcConnectionError:
                if attempt == ACT_TRIES - 1:
                    raise
                log.warning("e-stop (listener): the PLC write was refused (links busy); trying again")
        raise AssertionError("unreachable")

    def _after_safely(self, result: wire.EstopResult) -> None:
        try:
            self._after(result)
        except Exception:  # noqa: BLE001 - the outputs are at 0 already
            log.exception("after the e-stop")

    def _finish(self, conns: dict, c: _Conn, status: int, body: dict | None,
                headers: list[tuple[str, str]] | None = None) -> None:
        data = b"" if body is None else json.dumps(body).encode()
        head = [f"HTTP/1.1 {status} {REASONS.get(status, '')}", "Connection: close", "Cache-Control: no-store",
                f"Content-Length: {len(data)}"]
        if body is not None:
            head.append("Content-Type: application/json")
        head += [f"{k}: {v}" for k, v in headers or ()]
        try:
            c.sock.setblocking(True)
            c.sock.settimeout(0.2)  # a few hundred bytes: the kernel's buffer takes them at once
            c.sock.sendall(("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + data)
        except OSError:
            pass
        self._drop(conns, c)

    def _drop(self, conns: dict, c: _Conn) -> None:
        conns.pop(c.sock, None)
        try:
            self._sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()

    def close(self) -> None:
        self._closed.set()
        if self._supervisor.is_alive():
            self._supervisor.join(2)
        if self._thread is not None:
            self._thread.join(2)
        if self._sock is not None:
            try:
                self._sel.unregister(self._sock)
            except (KeyError, ValueError):
                pass
            self._sock.close()
        self._sel.close()
        self._after_pool.shutdown(wait=False)
