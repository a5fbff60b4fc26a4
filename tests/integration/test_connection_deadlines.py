"""The connection guard's deadline for an answer the client does not read (rig.api.connections).

A client that asks for a large answer and reads none of it keeps the transport's write buffer
full; uvicorn waits for it for ever. The guard aborts such a connection once its buffer has
stayed full for ``send_stall_s``. A uvicorn server with the guard runs in a thread of this
process; the one client is a socket that never reads.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest
import uvicorn

from rig.api import connections
from rig.api.connections import ConnectionLimits, guarded_protocol
from tests.stack import free_port

pytestmark = pytest.mark.timeout(60)

BIG = 64 * 1024 * 1024  # far more than loopback's socket buffers hold
STALL_S = 1.0


async def app(scope, receive, send):
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 200,
                "headers": [(b"content-type", b"application/octet-stream"), (b"content-length", str(BIG).encode())]})
    await send({"type": "http.response.body", "body": bytes(BIG)})


@pytest.fixture
def server(monkeypatch):
    monkeypatch.setattr(connections.STREAMS, "limit", None)  # guarded_protocol sets this process's budget
    limits = ConnectionLimits(max_connections=32, header_timeout_s=5.0, keep_alive_timeout_s=1.0,
                              body_timeout_s=2.0, send_stall_s=STALL_S)
    protocol = guarded_protocol(limits)
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, http=protocol, lifespan="off", log_level="warning")
    srv = uvicorn.Server(config)
    t = threading.Thread(target=lambda: asyncio.run(srv.serve()), daemon=True)
    t.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        assert time.monotonic() < deadline, "the test server did not start"
        time.sleep(0.02)
    yield port, protocol.registry
    srv.should_exit = True
    t.join(10)


def test_an_answer_nobody_reads_is_given_up_after_the_stall_deadline(server):
    port, registry = server
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(f"GET /big HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
        time.sleep(STALL_S + 2.0)  # read nothing: the server's buffer fills and stays full
        got, t0 = 0, time.monotonic()
        try:
            while True:
                chunk = s.recv(1 << 20)
                if not chunk:
                    break
                got += len(chunk)
        except ConnectionResetError:
            pass
    print(f"\nan unread {BIG >> 20} MB answer: the client got {got / 1e6:.2f} MB before the server aborted; "
          f"deadlines passed {registry.timed_out}")
    assert got < BIG  # the server gave up on it rather than wait for the reader
    assert registry.timed_out == 1
    assert time.monotonic() - t0 < 5
