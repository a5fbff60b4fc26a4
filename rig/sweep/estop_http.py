"""The e-stop's own HTTP listener, in the rig process: ``POST /estop`` on ``[service] estop_port``.

The API process's event loop serves a crowd of readers; an e-stop sent to ``/api/estop`` waits
behind whatever that loop is doing. This listener is a thread of the rig process (which serves
no reads) with a socket of its own: nothing but e-stops and their CORS preflights ever queue
there, and the PLC's e-stop word is written on this thread as soon as a request's head has
arrived and passed the checks.

- **Auth**: ``Authorization: Bearer <token>``, the API's token. The token lives in the API
  process; the rig process holds only its SHA-256 and its expiry (``wire.EstopAuth``, sent over
  the channel at start, after every ``POST /api/token/rotate``, and in the configuration line of
  a restarted rig process). Under ``rig serve`` both come from the service's token record in the
  channel directory instead (rig.sweep.token_record), which every API worker rotates and checks
  too. No token shared yet: 503, use ``/api/estop``.
- **Browsers**: a request with an ``Origin`` that is not the dashboard's (the API's allowed
  hosts) is refused; the dashboard's origin gets CORS headers for this one path (a preflight
  ``OPTIONS`` is answered with ``Access-Control-Allow-*``, cached 10 min).
- **Bounds**: one thread, non-blocking sockets (``selectors``): a slow client cannot hold the
  others. A head must arrive within ``HEAD_TIMEOUT_S`` and fit in ``MAX_HEAD_BYTES``; at most
  ``MAX_CONNECTIONS`` are open. Every answer closes its connection. The body is never read.
- **Parsing**: the request head is parsed by h11 (the HTTP/1.1 parser uvicorn uses for the
  API), not by hand: a malformed head is a 400 naming h11's reason, and an ``Authorization`` or
  ``Origin`` sent twice is refused as ambiguous rather than one of them picked.
- A PLC write the client refused because both links were busy is tried again (3 tries in all).
- After the answer is sent, ``after(result)`` (the e-stop's event in the store) runs on a
  thread of its own, so a store write never delays the next e-stop.

``/api/estop`` stays as it was: no token, answered by the API's outermost guard.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import selectors
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import h11

from rig.origins import origin_allowed
from rig.sweep import wire
from rig.sweep.token_record import TokenRecord, TokenRecordUnreadable

log = logging.getLogger(__name__)

PATH = "/estop"
HEAD_TIMEOUT_S = 1.0
MAX_HEAD_BYTES = 8192
MAX_CONNECTIONS = 64
PREFLIGHT_MAX_AGE_S = 600
ACT_TRIES = 3  # the PLC e-stop write, when the client found both links busy
REASONS = {200: "OK", 204: "No Content", 400: "Bad Request", 401: "Unauthorized", 403: "Forbidden",
           404: "Not Found", 405: "Method Not Allowed", 500: "Internal Server Error", 503: "Service Unavailable"}


def token_sha256(token: str) -> str:
    return hashlib.sha256(token.encode("ascii")).hexdigest()


class _Auth:
    """The API token's SHA-256 and when it expires: from the service's token record when there
    is one (``rig serve``: rig.sweep.token_record, shared with every API worker; its expiry is
    ``time.time()``), else as the API last sent it (``wire.EstopAuth``; time.monotonic; None = never)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._sha: bytes | None = None
        self._expires_at: float | None = None
        self.record: TokenRecord | None = None

    def set(self, auth: wire.EstopAuth) -> None:
        with self._lock:
            self._sha = bytes.fromhex(auth.sha256)
            self._expires_at = None if auth.expires_in_s is None else time.monotonic() + auth.expires_in_s

    def _current(self) -> tuple[bytes | None, float | None, float] | str:
        """(hash, expiry, now on the expiry's clock), or why there is none to check against."""
        if self.record is not None:
            try:
                state = self.record.current()
            except TokenRecordUnreadable as err:
                return f"{err}; use POST /api/estop"
            if state is not None:
                return state.sha256, state.expires_at, time.time()
        with self._lock:
            return self._sha, self._expires_at, time.monotonic()

    def check(self, authorization: str | None) -> tuple[int, str] | None:
        """None when the header carries the shared token, else (status, why)."""
        current = self._current()
        if isinstance(current, str):
            return 503, current
        sha, expires_at, now = current
        if sha is None:
            return 503, "the API has not shared its token with the rig process yet; use POST /api/estop"
        scheme, _, given = (authorization or "").partition(" ")
        given = given.lstrip(" ")
        if scheme.lower() != "bearer" or not given:
            return 401, "this e-stop needs 'Authorization: Bearer <token>' (POST /api/estop needs none)"
        try:
            sent = hashlib.sha256(given.encode("latin-1")).digest()
        except UnicodeEncodeError:
            sent = b""
        if not hmac.compare_digest(sent, sha):
            return 401, "the bearer token is wrong (or was rotated)"
        if expires_at is not None and now >= expires_at:
            return 401, "the bearer token has expired; restart the service with a new token"
        return None


def _head_size(request: h11.Request) -> int:
    """The bytes of a request head as sent (near enough: the request line and each header line)."""
    return len(request.method) + len(request.target) + 12 + sum(len(k) + len(v) + 4 for k, v in request.headers)


class _Conn:
    __slots__ = ("sock", "http", "deadline")

    def __init__(self, sock: socket.socket, deadline: float):
        self.sock, self.deadline = sock, deadline
        self.http = h11.Connection(h11.SERVER, max_incomplete_event_size=MAX_HEAD_BYTES)


class EstopListener:
    """``act()`` writes the PLC's e-stop and returns an ``EstopResult``; ``after(result)`` runs later."""

    def __init__(self, host: str, port: int, act: Callable[[], wire.EstopResult],
                 after: Callable[[wire.EstopResult], None], allowed_hosts: frozenset[str]):
        self.host, self.requested_port = host, port
        self._act, self._after = act, after
        self.allowed_hosts = allowed_hosts
        self.auth = _Auth()
        self.port: int | None = None
        self.error: str | None = None
        self.served = 0
        self._closed = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._after_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="estop-after")
        self._sock: socket.socket | None = None
        try:
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(128)
            sock.setblocking(False)
            self._sock = sock
            self.port = sock.getsockname()[1]
        except OSError as err:  # the rig process still runs: /api/estop and the watchdog remain
            self.error = f"the e-stop listener cannot listen on {host}:{port}: {err.strerror or err}"
            log.error("%s; the dashboard falls back to POST /api/estop", self.error)
        self._thread = threading.Thread(target=self._loop, name="rig-estop-http", daemon=True)

    def start(self) -> "EstopListener":
        if self._sock is not None:
            self._sel.register(self._sock, selectors.EVENT_READ, None)
            self._thread.start()
        return self

    def info(self) -> dict:
        return {"port": self.port, "path": PATH, "error": self.error}

    # ------------------------------------------------------------ the loop

    def _loop(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -10)
        except (OSError, AttributeError):
            pass  # needs CAP_SYS_NICE; the thread still has no queue before it
        conns: dict[socket.socket, _Conn] = {}
        while not self._closed.is_set():
            now = time.monotonic()
            timeout = min((c.deadline for c in conns.values()), default=now + 0.5) - now
            for key, _ in self._sel.select(max(0.0, min(timeout, 0.5))):
                if key.data is None:
                    self._accept(conns)
                else:
                    self._read(conns, key.data)
            now = time.monotonic()
            for c in [c for c in conns.values() if c.deadline <= now]:
                self._finish(conns, c, 400, {"detail": f"the request head did not arrive within {HEAD_TIMEOUT_S:g} s"})

    def _accept(self, conns: dict) -> None:
        assert self._sock is not None
        while True:
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                if self._closed.is_set():
                    return
                continue
            if len(conns) >= MAX_CONNECTIONS:
                sock.close()  # a flood; the e-stops already waiting are served first
                continue
            sock.setblocking(False)
            c = _Conn(sock, time.monotonic() + HEAD_TIMEOUT_S)
            conns[sock] = c
            self._sel.register(sock, selectors.EVENT_READ, c)

    def _read(self, conns: dict, c: _Conn) -> None:
        try:
            chunk = c.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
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
        if origin is not None:
            if not origin_allowed(origin, self.allowed_hosts):
                log.warning("e-stop listener: refused a page of the foreign origin %r", origin[:100])
                return self._finish(conns, c, 403, {"detail": "a page of another site may not e-stop the rig"})
            cors = [("Access-Control-Allow-Origin", origin), ("Vary", "Origin")]
        if target.split("?", 1)[0] != PATH:
            return self._finish(conns, c, 404, {"detail": f"this listener serves POST {PATH} only"}, cors)
        if method == "OPTIONS":  # the dashboard's CORS preflight (it sends Authorization)
            return self._finish(conns, c, 204, None, cors + [
                ("Access-Control-Allow-Methods", "POST"), ("Access-Control-Allow-Headers", "Authorization"),
                ("Access-Control-Max-Age", str(PREFLIGHT_MAX_AGE_S))])
        if method != "POST":
            return self._finish(conns, c, 405, {"detail": f"POST {PATH}"}, cors + [("Allow", "POST, OPTIONS")])
        refused = self.auth.check(headers.get("authorization"))
        if refused is not None:
            return self._finish(conns, c, refused[0], {"detail": refused[1]}, cors)
        try:
            result = self._act_with_retries()
        except Exception as err:  # noqa: BLE001 - the caller must learn that it failed
            log.exception("e-stop (listener) failed")
            e = wire.wire_error(err)
            status = 503 if e.kind == wire.ErrorKind.unreachable else 500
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
        if self._sock is not None:
            self._thread.join(2)
            try:
                self._sel.unregister(self._sock)
            except (KeyError, ValueError):
                pass
            self._sock.close()
        self._sel.close()
        self._after_pool.shutdown(wait=False)
