"""Connections pinned by a request body that never comes (``rig.api.connections``).

The attack: a request that says ``Transfer-Encoding: chunked`` and is answered before its body
is read (a foreign Host gets 400, a foreign Origin 403, at a sweep's start and at the e-stop), then one byte of
the body and silence. Before the fix that byte cancelled uvicorn's keep-alive timer and h11 sat
in ``SEND_BODY``, a state the guard neither timed nor evicted: with ``max_connections = 64`` the
64 first such connections stayed open and every newcomer was reset, health and the e-stop
included. Now an answer sent before the body was read says ``Connection: close`` and the server
closes the connection, and a connection waiting for a body has a deadline and may be evicted.

The attack runs in a process of its own (its sockets, its loops), bounded in count and time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import httpx
import pytest

from tests.serve_rig import rig_serve, wait_ready

pytestmark = pytest.mark.timeout(300)

CAP = 64  # the service's max_connections here
PINNERS = 240  # attack connections: almost four times the cap
BOUND_S = 5.0  # health and the e-stop must answer within this while the attack holds its sockets
CLOSE_BOUND_S = 5.0  # the server must have closed every answered attack connection within this

ATTACK = r'''
import json, select, socket, sys, time
port, n = int(sys.argv[1]), int(sys.argv[2])
kinds = [
    (b"POST /api/sweeps HTTP/1.1\r\nHost: evil.example\r\n", 400),
    (b"POST /api/sweeps HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nOrigin: http://evil.example\r\n" % port, 403),
    (b"POST /api/estop HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nOrigin: http://evil.example\r\n" % port, 403),
]
socks, answered, statuses, reset = [], 0, {}, 0
t_end = time.monotonic() + 60
for i in range(n):
    if time.monotonic() > t_end:
        break
    head, _ = kinds[i % len(kinds)]
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        s.sendall(head + b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
        got = b""
        while b"\r\n\r\n" not in got and len(got) < 65536:
            chunk = s.recv(65536)
            if not chunk:
                break
            got += chunk
        if not got:
            reset += 1
            s.close()
            continue
        code = int(got.split(b" ", 2)[1])
        statuses[code] = statuses.get(code, 0) + 1
        answered += 1
        s.sendall(b"1")  # one byte of the chunked body, then silence
    except OSError:
        reset += 1
        s.close()
        continue
    socks.append((s, time.monotonic()))
# which of the answered connections has the server closed, within the bound after its answer
for s, _ in socks:
    s.setblocking(False)
closed, deadline = set(), time.monotonic() + %(close_bound)s
while len(closed) < len(socks) and time.monotonic() < deadline:
    live = [s for s, _ in socks if s not in closed]
    ready, _, _ = select.select(live, [], [], 0.2)
    for s in ready:
        try:
            while s.recv(65536):
                pass
        except (BlockingIOError, socket.timeout):
            continue
        except OSError:
            pass
        closed.add(s)
print(json.dumps({"opened": n, "answered": answered, "statuses": statuses, "reset": reset,
                  "closed_by_server": len(closed), "held_open": len(socks) - len(closed)}), flush=True)
sys.stdin.readline()  # hold every socket until the test has called health and the e-stop
'''.replace("%(close_bound)s", repr(CLOSE_BOUND_S))


def _timed(fn):
    t0 = time.monotonic()
    try:
        r = fn()
    except httpx.HTTPError as err:
        return None, time.monotonic() - t0, repr(err)
    return r, time.monotonic() - t0, None


def test_answers_before_the_body_close_their_connection_and_cannot_pin_the_server(tmp_path):
    with rig_serve(tmp_path, service={"max_connections": CAP, "body_timeout_s": 3.0}) as served:
        wait_ready(served)
        attack = subprocess.Popen([sys.executable, "-c", ATTACK, str(served.port), str(PINNERS)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            line = attack.stdout.readline()  # the attack bounds itself (60 s of connects, 5 s of waiting)
            assert line, "the attack process printed nothing"
            report = json.loads(line)
            health, t_health, err_h = _timed(lambda: httpx.get(f"{served.url}/api/health", timeout=BOUND_S))
            estop, t_estop, err_e = _timed(lambda: httpx.post(f"{served.url}/api/estop", timeout=BOUND_S))
        finally:
            attack.stdin.close()
            attack.wait(30)
        print(f"\npinning attack: {report}; health {t_health * 1000:.0f} ms ({err_h or health.status_code}), "
              f"e-stop {t_estop * 1000:.0f} ms ({err_e or estop.status_code})")
        assert report["answered"] == PINNERS, report  # before: 64, the rest reset at connect
        assert report["closed_by_server"] == PINNERS, report  # before: 0, every one held open
        assert health is not None and health.status_code == 200 and t_health < BOUND_S, err_h
        assert estop is not None and estop.status_code == 200 and t_estop < BOUND_S, err_e
        assert estop.json()["estop"] is True


def test_a_body_that_never_comes_is_closed_by_its_deadline(tmp_path):
    """A request head that promises a body, then nothing: the body guard answers 408 at
    ``body_timeout_s`` and the connection is closed, and the cap may close such a connection for a
    newcomer before that."""
    import socket

    with rig_serve(tmp_path, service={"max_connections": 16, "body_timeout_s": 2.0}) as served:
        wait_ready(served)
        head = (f"POST /api/sweeps HTTP/1.1\r\nHost: 127.0.0.1:{served.port}\r\n"
                "Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{").encode()
        socks = []
        try:
            for _ in range(40):  # more than the cap: the longest-waiting are closed for newcomers
                s = socket.create_connection(("127.0.0.1", served.port), timeout=10)
                s.sendall(head)
                socks.append(s)
            r, t, err = _timed(lambda: httpx.get(f"{served.url}/api/health", timeout=BOUND_S))
            assert r is not None and r.status_code == 200, err
            t0, open_after = time.monotonic(), 0
            for s in socks:  # each ends within the body deadline (2 s) plus the grace, or sooner
                s.settimeout(max(0.1, 10 - (time.monotonic() - t0)))
                try:
                    while s.recv(65536):
                        pass
                except TimeoutError:
                    open_after += 1
                except OSError:
                    pass
            print(f"\n40 unfinished bodies at a cap of 16: health {t * 1000:.0f} ms; all closed within "
                  f"{time.monotonic() - t0:.1f} s; still open {open_after}")
            assert open_after == 0
        finally:
            for s in socks:
                s.close()
