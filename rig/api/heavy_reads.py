"""A bound on the GETs that each hold an API worker thread for long: a sweep's export (its sweep
folder written and zipped) and a point re-simulated against another model version (``?model=N``).

Anyone may ask for them without a token, and a page of another site can, with ``<img>`` tags:
eight exports at once took every worker thread but the e-stop's guard, health took 18.4 s and 8 of
28 ``POST /api/estop`` answered 503. At most ``HEAVY_AT_ONCE`` of them run at once in an API
process; one more is refused at once (503 with ``Retry-After`` and why), on the event loop, so
the others keep the threads health, the polls and the commands need. A slot is held until the
answer is sent, so a slow reader holds its zip's memory only in one of the few slots (and no
longer than the connection guard's deadline for an answer the client does not read).
"""

from __future__ import annotations

import json
import re

HEAVY_AT_ONCE = 2
RETRY_AFTER_S = 2

_EXPORT = re.compile(r"/api/sweeps/[^/]+/export")
_POINT = re.compile(r"/api/sweeps/[^/]+/points/[^/]+")


def heavy_kind(scope) -> str | None:
    """What heavy read a request is, or None."""
    if scope["type"] != "http" or scope["method"] not in ("GET", "HEAD"):
        return None
    path = scope["path"]
    if _EXPORT.fullmatch(path):
        return "export"
    if _POINT.fullmatch(path) and any(part.split(b"=", 1)[0] == b"model"
                                     for part in scope.get("query_string", b"").split(b"&")):
        return "re-simulation"
    return None


class HeavyReads:
    """ASGI middleware: at most ``limit`` heavy reads at once (on the event loop: no lock needed)."""

    def __init__(self, app, limit: int = HEAVY_AT_ONCE):
        self.app = app
        self.limit = limit
        self.running = 0
        self.refused = 0

    async def __call__(self, scope, receive, send):
        kind = heavy_kind(scope)
        if kind is None:
            return await self.app(scope, receive, send)
        if self.running >= self.limit:
            self.refused += 1
            body = json.dumps({"detail": f"{self.running} exports or re-simulations are running, the most this "
                                         f"service runs at once (the others keep its threads for health, the "
                                         f"e-stop and the commands); retry in {RETRY_AFTER_S} s"}).encode()
            await send({"type": "http.response.start", "status": 503,
                        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                    (b"retry-after", str(RETRY_AFTER_S).encode())]})
            await send({"type": "http.response.body", "body": body})
            return
        self.running += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.running -= 1
