"""ASGI guards in front of the API: the e-stop first, then who may call, then how much they may send.

From the outside in (``install_guards`` registers them in this order):

1. ``SecurityHeaders``: every answer forbids framing (``X-Frame-Options: DENY`` and CSP
   ``frame-ancestors 'none'``) and carries a strict Content-Security-Policy.
2. ``EstopFirst``: ``POST /api/estop`` is answered here, before any check that could refuse it.
   Its body is never read (a 10 MB body used to get 413 and no e-stop), it needs no token and
   no Host match. The one thing that refuses it is a *browser* ``Origin`` that is not the
   dashboard's own: a page of another site must not be able to stop the rig with a no-cors
   ``fetch``. A client that sends no ``Origin`` (curl, a script, a PLC panel) is not a browser
   page of another site, so it always gets its e-stop.
3. ``SameOrigin``: the ``Host`` header must name this service (``[service] allowed_hosts`` plus
   the bound address at its port; not ``localhost``: rig.auth.origins), against DNS rebinding; a call that
   changes anything (any method but GET, HEAD, OPTIONS) from a foreign ``Origin`` is refused.
4. ``BodyLimit``: bodies over ``max_body_bytes`` get 413 before more than that is read, and a
   body must arrive within ``body_timeout_s``.
"""

from __future__ import annotations

import asyncio
import inspect
import json
import logging
import re
from collections.abc import Awaitable, Callable

from rig.api.errors import json_safe, safe_text
from rig.auth.origins import allowed_hosts, host_port, origin_allowed, origin_malformed
from rig.errors import RigError

log = logging.getLogger(__name__)

ESTOP_PATH = "/api/estop"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

# The dashboard loads only its own files (plotly.js included) and talks only to its own origin.
# Styles may be inline: plotly.js sets style attributes on the SVG it draws.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
       "font-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
       "frame-ancestors 'none'")
SECURITY_HEADERS = [
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-resource-policy", b"same-origin"),
]


async def _answer(send, status: int, content, headers: tuple[tuple[bytes, bytes], ...] | list[tuple[bytes, bytes]] = ()) -> None:
    body = json.dumps(json_safe(content), ensure_ascii=True, allow_nan=False).encode("ascii")
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


def _header(scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k == name:
            return v.decode("latin-1")
    return None


# ---------------------------------------------------------------- the middlewares


_HOSTNAME = re.compile(r"[a-z0-9.-]{1,253}|\[[0-9a-f:.]{2,45}\]")


def _csp_with_estop(csp: bytes, host_header: str | None, port: int | None) -> bytes:
    """The CSP that lets the dashboard reach the rig process's e-stop listener (rig.sweep.estop_http)
    at the host it was loaded from: ``connect-src 'self' http://HOST:PORT``."""
    if not port or not host_header:
        return csp
    hp = host_port(host_header, 80)
    name = hp.rsplit(":", 1)[0] if hp else ""
    if not _HOSTNAME.fullmatch(name):
        return csp
    return csp.replace(b"connect-src 'self'", f"connect-src 'self' http://{name}:{int(port)}".encode(), 1)


class SecurityHeaders:
    """Adds the anti-framing headers to every answer, and the CSP unless the route set its own.
    ``estop_port()``: the e-stop listener's port, which the CSP lets the dashboard connect to."""

    def __init__(self, app, csp: str = CSP, estop_port: Callable[[], int | None] | None = None):
        self.app = app
        self.csp = csp.encode()
        self.estop_port = estop_port

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(msg):
            if msg["type"] == "http.response.start":
                headers = list(msg.get("headers", []))
                have = {k.lower() for k, _ in headers}
                headers += [(k, v) for k, v in SECURITY_HEADERS if k not in have]
                if b"content-security-policy" not in have:
                    port = self.estop_port() if self.estop_port is not None else None
                    headers.append((b"content-security-policy", _csp_with_estop(self.csp, _header(scope, b"host"), port)))
                msg = {**msg, "headers": headers}
            await send(msg)

        return await self.app(scope, receive, send_with_headers)


class EstopFirst:
    """``POST /api/estop`` acts here, before a size, auth, Host or parse check could refuse it."""

    def __init__(self, app, act: Callable[[], dict | Awaitable[dict]], status_of: Callable[[RigError], int],
                 hosts: frozenset[str]):
        self.app = app
        self.act = act
        self.status_of = status_of
        self.hosts = hosts

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["path"] != ESTOP_PATH or scope["method"] != "POST":
            return await self.app(scope, receive, send)
        origin = _header(scope, b"origin")
        malformed = origin_malformed(origin) if origin is not None else None
        if malformed is not None:  # no browser sends it: refused before anything could trip over it
            return await _answer(send, 400, {"detail": f"{malformed}; send a valid Origin or none"})
        if origin is not None and not origin_allowed(origin, self.hosts):
            log.warning("e-stop refused: a page of the foreign origin %s asked for it", safe_text(origin, 100))
            return await _answer(send, 403, {"detail": f"a page of another site ({safe_text(origin, 100)}) may not "
                                                       "e-stop the rig; use the dashboard or a client without Origin"})
        try:
            # the body is never read: the answer closes the connection (rig.api.connections).
            # An act that returns an awaitable is awaited: it does its I/O on the loop without blocking it
            result = self.act()
            if inspect.isawaitable(result):
                result = await result
        except RigError as err:
            return await _answer(send, self.status_of(err), {"detail": safe_text(str(err), 2000), "error": type(err).__name__})
        except Exception as err:  # noqa: BLE001 - the client must learn that its e-stop did not reach the PLC
            log.exception("e-stop failed")
            return await _answer(send, 500, {"detail": f"the e-stop failed ({type(err).__name__}: {safe_text(str(err))}); "
                                                       "the PLC watchdog zeroes the outputs within 500 ms",
                                             "error": type(err).__name__})
        return await _answer(send, 200, result)


class SameOrigin:
    """The Host header must name this service; a mutating call from a foreign Origin is refused."""

    def __init__(self, app, hosts: frozenset[str], default_port: int):
        self.app = app
        self.hosts = hosts
        self.default_port = default_port

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        host = _header(scope, b"host")
        hp = host_port(host, 80) if host is not None else None
        if hp is None or hp not in self.hosts:
            return await _answer(send, 400, {"detail": f"Host {safe_text(host or '', 100)!r} is not a name of this service "
                                                       "(DNS rebinding guard); add it to [service] allowed_hosts"})
        if scope["method"] not in SAFE_METHODS:
            origin = _header(scope, b"origin")
            malformed = origin_malformed(origin) if origin is not None else None
            if malformed is not None:
                return await _answer(send, 400, {"detail": f"{malformed}; send a valid Origin or none"})
            if origin is not None and not origin_allowed(origin, self.hosts):
                return await _answer(send, 403, {"detail": f"a page of another site ({safe_text(origin, 100)}) may not "
                                                           f"call {scope['method']} {safe_text(scope['path'], 100)}"})
        return await self.app(scope, receive, send)


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` with 413, before more than that is read, and bodies
    that take longer than ``timeout_s`` to arrive with 408.

    A declared ``Content-Length`` over the limit is refused at once, and a chunked body is counted
    as it arrives and refused as soon as it passes the limit (it is never buffered whole). The body
    read so far is handed on to the app unchanged.
    """

    def __init__(self, app, max_bytes: int, timeout_s: float = 30.0):
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    async def _refuse(self, send, status: int, why: str) -> None:
        await _answer(send, status, {"detail": why}, [(b"connection", b"close")])

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        too_big = f"request body exceeds {self.max_bytes} bytes"
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                if not value.isdigit() or len(value) > 18 or int(value) > self.max_bytes:  # bytes: ASCII digits only
                    return await self._refuse(send, 413, too_big if value.isdigit() else "invalid Content-Length")
        chunks, total = [], 0
        try:
            async with asyncio.timeout(self.timeout_s):
                while True:
                    msg = await receive()
                    if msg["type"] != "http.request":  # the client went away
                        return
                    chunk = msg.get("body", b"")
                    total += len(chunk)
                    if total > self.max_bytes:
                        return await self._refuse(send, 413, too_big)
                    chunks.append(chunk)
                    if not msg.get("more_body", False):
                        break
        except TimeoutError:
            return await self._refuse(send, 408, f"the request body did not arrive within {self.timeout_s:g} s")
        body, replayed = b"".join(chunks), False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # http.disconnect, for streaming responses

        return await self.app(scope, replay, send)


def install_guards(app, service_settings, estop: Callable[[], dict | Awaitable[dict]], status_of: Callable[[RigError], int],
                   estop_port: Callable[[], int | None] | None = None) -> None:
    """Register the guards on a FastAPI app, in the order of the module's doc (the last added is the outermost)."""
    hosts = allowed_hosts(service_settings)
    app.add_middleware(BodyLimit, max_bytes=service_settings.max_body_bytes, timeout_s=service_settings.body_timeout_s)
    app.add_middleware(SameOrigin, hosts=hosts, default_port=service_settings.port)
    app.add_middleware(EstopFirst, act=estop, status_of=status_of, hosts=hosts)
    app.add_middleware(SecurityHeaders, estop_port=estop_port)
    app.state.allowed_hosts = hosts
    app.state.service_settings = service_settings  # rig.api.connections.server_config reads its limits
