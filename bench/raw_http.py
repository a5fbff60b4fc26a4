"""A lean HTTP/1.1 client for the load bench: one keep-alive connection per reader on asyncio
streams, no decompression, no header objects.

The load shares the machine's 2 cores with the service it measures. httpx's AsyncClient cost
about as much CPU per request as the API itself (~1-2 ms of a core per request, per thread
from ``/proc/self/task/*/stat``; docs/reliability.md, "Load"), so 100 httpx readers slowed the
service they timed. This client reads the status, the headers it needs (ETag,
Content-Length, Transfer-Encoding) and skips the body. It asks for gzip, as a browser does, and
never unpacks it.
"""

from __future__ import annotations

import asyncio


class RawResponse:
    __slots__ = ("status", "headers", "body")

    def __init__(self, status: int, headers: dict[str, str], body: bytes):
        self.status, self.headers, self.body = status, headers, body


class RawConnection:
    """One keep-alive connection to ``host:port``; reconnects when the server closed it."""

    def __init__(self, host: str, port: int, timeout_s: float = 30.0):
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._r: asyncio.StreamReader | None = None
        self._w: asyncio.StreamWriter | None = None

    async def _open(self) -> None:
        self._r, self._w = await asyncio.open_connection(self.host, self.port)

    async def close(self) -> None:
        if self._w is not None:
            self._w.close()
            try:
                await self._w.wait_closed()
            except OSError:
                pass
        self._r = self._w = None

    async def request(self, method: str, path: str, headers: dict[str, str] | None = None,
                      body: bytes = b"") -> RawResponse:
        return await asyncio.wait_for(self._request(method, path, headers or {}, body), self.timeout_s)

    async def _request(self, method, path, headers, body) -> RawResponse:
        head = [f"{method} {path} HTTP/1.1", f"Host: {self.host}:{self.port}", "Accept-Encoding: gzip"]
        head += [f"{k}: {v}" for k, v in headers.items()]
        if body or method in ("POST", "PUT"):
            head.append(f"Content-Length: {len(body)}")
        data = ("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + body
        for attempt in (0, 1):  # a keep-alive connection the server closed: once more on a new one
            if self._w is None:
                await self._open()
            assert self._r is not None and self._w is not None
            try:
                self._w.write(data)
                await self._w.drain()
                return await self._read(method)
            except (ConnectionError, asyncio.IncompleteReadError):
                await self.close()
                if attempt:
                    raise
        raise AssertionError("unreachable")

    async def _read(self, method: str) -> RawResponse:
        assert self._r is not None
        raw = await self._r.readuntil(b"\r\n\r\n")
        lines = raw.decode("latin-1").split("\r\n")
        status = int(lines[0].split(" ", 2)[1])
        headers = {}
        for line in lines[1:]:
            if line:
                k, _, v = line.partition(":")
                headers[k.strip().lower()] = v.strip()
        body = b""
        if method != "HEAD" and status >= 200 and status not in (204, 304):
            if headers.get("transfer-encoding", "").lower() == "chunked":
                parts = []
                while True:
                    size = int((await self._r.readuntil(b"\r\n")).split(b";")[0], 16)
                    if size == 0:
                        await self._r.readuntil(b"\r\n")
                        break
                    parts.append(await self._r.readexactly(size + 2))
                body = b"".join(p[:-2] for p in parts)
            elif "content-length" in headers:
                body = await self._r.readexactly(int(headers["content-length"]))
            else:  # the body runs to the end of the connection
                body = await self._r.read()
                await self.close()
        if headers.get("connection", "").lower() == "close":
            await self.close()
        return RawResponse(status, headers, body)


async def one_request(host: str, port: int, method: str, path: str, headers: dict[str, str] | None = None,
                      timeout_s: float = 30.0) -> RawResponse:
    """A request on a connection of its own (the e-stop presses: connect included in the time)."""
    conn = RawConnection(host, port, timeout_s)
    try:
        return await conn.request(method, path, headers)
    finally:
        await conn.close()
