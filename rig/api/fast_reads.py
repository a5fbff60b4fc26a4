"""The polled reads answered from the cache on the event loop, before FastAPI's routing.

A dashboard polls the sweep, the list, a point and health every second. When nothing was
committed since a resource was built (``RigService.change_token``: SQLite's data_version and
the file of unrecorded ends, no table read), the answer is in memory: a 304 for the ETag the
client holds, or the body (gzipped once per version, ``GzipCache``). That costs no thread hop,
no dependency solving and no query.

When the store changed (every commit of the rig process changes the token, several a second
during a sweep), the first poll of a resource revalidates it in a worker thread, and every
poll of the same resource that arrives meanwhile waits for that one answer instead of
rebuilding it too: one rebuild per change, not one per reader. (Without it, each of those polls
went on to the routes and queued for the 8 worker threads; in the load bench's dashboard
profile, two runs each alternated at load average 4.5-8.8, the GET p99 was 935 and 989 ms
without it, 499 and 644 ms with it.)
Health: the first poll after the status expired (100 ms, or at once after a command of this
process: an e-stop, an abort) asks the rig process and waits for its answer; the polls that
arrive while it is asking get the last status at once (at most ``RigService.RIG_STATUS_STALE_S``,
2 s, old), as ``RigService.rig_status`` does for its callers: the rig process answers within
milliseconds, but at a point's end it is busy, and a crowd of polls should not queue behind it.
Everything else (a query string, an id that is not a plain number, an unknown sweep, a
revalidation that failed) goes on to the routes in rig.api.app, which answer it, errors
included, as before. The routes stay the documented API.
"""

from __future__ import annotations

import asyncio
import gzip
import re
import threading

import anyio.to_thread
import pydantic_core

GZIP_MIN_BYTES = 1024  # a sweep resource, a point's curves, the list; not the small answers
GZIP_LEVEL = 6

_SWEEP = re.compile(r"/api/sweeps/([1-9][0-9]{0,17})")
_POINT = re.compile(r"/api/sweeps/([1-9][0-9]{0,17})/points/(0|[1-9][0-9]{0,8})")


class GzipCache:
    """gzip of a body, computed once per ETag (a strong ETag names the exact bytes)."""

    SIZE = 128

    def __init__(self):
        self._lock = threading.Lock()
        self._by_etag: dict[str, bytes] = {}

    def get(self, etag: str, body: bytes) -> bytes:
        with self._lock:
            hit = self._by_etag.get(etag)
        if hit is not None:
            return hit
        gz = gzip.compress(body, compresslevel=GZIP_LEVEL, mtime=0)
        with self._lock:
            self._by_etag[etag] = gz
            while len(self._by_etag) > self.SIZE:
                self._by_etag.pop(next(iter(self._by_etag)))
        return gz


def accepts_gzip(accept_encoding: str | None) -> bool:
    return accept_encoding is not None and "gzip" in accept_encoding.lower()  # as Starlette's GZipMiddleware decides


def matches(if_none_match: str | None, etag: str) -> bool:
    if not if_none_match:
        return False
    tags = [t.strip() for t in if_none_match.split(",")]
    return "*" in tags or any(t.removeprefix("W/") == etag for t in tags)


def conditional_parts(body: bytes, etag: str | None, if_none_match: str | None, accept_encoding: str | None,
                      gz: GzipCache) -> tuple[int, bytes, list[tuple[str, str]]]:
    """Status, body and headers of a JSON answer: 304 for the ETag held, else the body, gzipped when it pays."""
    headers = [("cache-control", "no-cache")]
    if etag is not None:
        headers.append(("etag", etag))  # no-cache: revalidate every time, a 304 is cheap
        if matches(if_none_match, etag):
            return 304, b"", headers
    if len(body) >= GZIP_MIN_BYTES:
        headers.append(("vary", "Accept-Encoding"))
        if etag is not None and accepts_gzip(accept_encoding):
            body = gz.get(etag, body)
            headers.append(("content-encoding", "gzip"))
    return 200, body, headers


class FastReads:
    """ASGI middleware: the cached answers of the polled GETs (see the module's doc)."""

    def __init__(self, app, service, gz: GzipCache):
        self.app = app
        self.service = service
        self.gz = gz
        # path -> the revalidation under way (its answer: (body, ETag), or None to go to the route)
        self._inflight: dict[str, asyncio.Future] = {}
        # health's revalidation has a thread of its own: it never waits behind the shared worker threads
        self._health_limiter: anyio.CapacityLimiter | None = None

    def _cached(self, path: str):
        svc = self.service
        if path == "/api/health":
            h = svc.fresh_health()
            return None if h is None else (pydantic_core.to_json(h), None)
        if path == "/api/sweeps":
            return svc.fresh_list()
        m = _SWEEP.fullmatch(path)
        if m:
            return svc.fresh_sweep(int(m.group(1)))
        m = _POINT.fullmatch(path)
        if m:
            return svc.fresh_point(int(m.group(1)), int(m.group(2)))
        return None

    def _recent_health(self):
        """While one poll asks the rig process for its status, the others get health from the last
        status (at most RIG_STATUS_STALE_S old); None when no poll is asking (this one asks) or the
        last status is older."""
        if "/api/health" not in self._inflight:  # nobody is asking: this poll asks, and waits for it
            return None
        svc = self.service
        try:
            h = svc.fresh_health(svc.RIG_STATUS_STALE_S)
        except Exception:  # noqa: BLE001 - the route answers it
            return None
        return None if h is None else (pydantic_core.to_json(h), None)

    def _revalidate(self, path: str):
        """The resource of ``path`` checked against the store and rebuilt if it changed (the
        same calls the routes make, which refill the cache); None when ``path`` is not one."""
        svc = self.service
        if path == "/api/health":
            return pydantic_core.to_json(svc.health()), None
        if path == "/api/sweeps":
            return svc.list_json_etag()
        m = _SWEEP.fullmatch(path)
        if m:
            return svc.sweep_json(int(m.group(1)))
        m = _POINT.fullmatch(path)
        if m:
            return svc.point_json(int(m.group(1)), int(m.group(2)))
        return None

    async def _shared_revalidation(self, path: str):
        """One revalidation of ``path`` at a time; the polls that arrive meanwhile share its answer."""
        pending = self._inflight.get(path)
        if pending is not None:
            return await asyncio.shield(pending)
        future = asyncio.get_running_loop().create_future()
        self._inflight[path] = future
        answer = None  # also when this poll is cancelled (its client left): the waiters go to the route
        try:
            limiter = None
            if path == "/api/health":
                if self._health_limiter is None:
                    self._health_limiter = anyio.CapacityLimiter(1)
                limiter = self._health_limiter
            answer = await anyio.to_thread.run_sync(self._revalidate, path, limiter=limiter)
        except Exception:  # noqa: BLE001 - the route answers it (404, 503, ...), with its error mapping
            pass
        finally:
            del self._inflight[path]
            future.set_result(answer)
        return answer

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "GET" or scope.get("query_string") \
                or not scope["path"].startswith("/api/"):
            return await self.app(scope, receive, send)
        try:
            hit = self._cached(scope["path"])
        except Exception:  # noqa: BLE001 - the route answers it, with its error mapping
            hit = None
        path = scope["path"]
        if path == "/api/health" and hit is None:
            hit = self._recent_health()
        if hit is None and (_SWEEP.fullmatch(path) or _POINT.fullmatch(path) or path in ("/api/health", "/api/sweeps")):
            hit = await self._shared_revalidation(path)
        if hit is None:
            return await self.app(scope, receive, send)
        body, etag = hit
        inm = ae = None
        for k, v in scope.get("headers", ()):
            if k == b"if-none-match":
                inm = v.decode("latin-1")
            elif k == b"accept-encoding":
                ae = v.decode("latin-1")
        status, out, headers = conditional_parts(body, etag, inm, ae, self.gz)
        raw = [(k.encode(), v.encode()) for k, v in headers]
        if status == 200:
            raw.append((b"content-type", b"application/json"))
        if status != 304:  # a 304 has no body, and its length would be the 200's
            raw.append((b"content-length", str(len(out)).encode()))
        await send({"type": "http.response.start", "status": status, "headers": raw})
        await send({"type": "http.response.body", "body": out})
