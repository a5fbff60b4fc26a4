"""Exports cannot take the API's threads (rig.api.heavy_reads).

Eight unauthenticated export downloads at once (a foreign page's ``<img>`` tags can start them)
took every API worker thread building zips: health took 18.4 s and 8 of 28 ``POST /api/estop``
answered 503. Now at most two heavy reads run at once and the others get 503 with Retry-After
at once; health revalidates on a thread of its own; the e-stop's call is non-blocking I/O.

The attack runs in a process of its own: 8 clients, each asking for the export of a 36-run
sweep, reading the answer slowly for up to 1 s, then asking again, for a bounded time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import httpx
import pytest

from tests.serve_rig import AUTH, rig_serve, wait_ready

pytestmark = pytest.mark.timeout(300)

CLIENTS = 8
ATTACK_S = 15.0
HEALTH_BOUND_S = 2.0  # health must answer within this during the attack (before: 18.4 s in the report)
ESTOP_BOUND_S = 1.0  # the API's e-stop budget (beyond it the answer is a 503)
DATA = Path(__file__).resolve().parents[1] / "data" / "practice_junction.tar.xz"

ATTACK = r'''
import json, socket, sys, threading, time
port, sweep, clients, seconds = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
t_end = time.monotonic() + seconds
counts = {}
lock = threading.Lock()
def client():
    while time.monotonic() < t_end:
        s = socket.create_connection(("127.0.0.1", port), timeout=30)
        try:
            s.sendall(b"GET /api/sweeps/%d/export HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % (sweep, port))
            head = s.recv(4096)
            code = head.split(b" ", 2)[1].decode() if head else "closed"
            with lock:
                counts[code] = counts.get(code, 0) + 1
            stop = min(t_end, time.monotonic() + 1.0)
            while time.monotonic() < stop:  # a slow reader: 4 KB every 50 ms
                if not s.recv(4096):
                    break
                time.sleep(0.05)
            if code != "200":
                time.sleep(0.2)
        except OSError as err:
            with lock:
                counts[type(err).__name__] = counts.get(type(err).__name__, 0) + 1
        finally:
            s.close()
threads = [threading.Thread(target=client) for _ in range(clients)]
for t in threads:
    t.start()
for t in threads:
    t.join(seconds + 60)
print(json.dumps(counts), flush=True)
'''


@pytest.mark.serial  # holds the e-stop's 1 s budget while it loads both cores with exports
def test_eight_export_downloads_leave_health_and_the_estop_answering(tmp_path):
    root = tmp_path / "sweeps"
    root.mkdir()
    with tarfile.open(DATA) as tar:
        tar.extractall(root, filter="data")
    folder = next(p.name for p in root.iterdir() if p.is_dir())
    with rig_serve(tmp_path, service={"export_root": json.dumps(str(root))}) as served:
        wait_ready(served)
        r = httpx.post(f"{served.url}/api/sweeps/import", json={"folder": folder}, headers=AUTH, timeout=120)
        assert r.status_code == 201, r.text
        sweep = r.json()["id"]
        t0 = time.monotonic()
        one = httpx.get(f"{served.url}/api/sweeps/{sweep}/export", timeout=120)
        assert one.status_code == 200
        print(f"\none export alone: {len(one.content) / 1e6:.1f} MB in {time.monotonic() - t0:.2f} s")
        attack = subprocess.Popen([sys.executable, "-c", ATTACK, str(served.port), str(sweep), str(CLIENTS), str(ATTACK_S)],
                                  stdout=subprocess.PIPE, text=True)
        health, estops = [], []
        try:
            time.sleep(1.0)  # the downloads are under way
            t_end = time.monotonic() + ATTACK_S - 3
            while time.monotonic() < t_end:
                time.sleep(0.3)  # health's cached status is older than its 100 ms: each poll revalidates
                t0 = time.monotonic()
                try:
                    code = httpx.get(f"{served.url}/api/health", timeout=30).status_code
                except httpx.HTTPError as err:
                    code = type(err).__name__
                health.append((code, time.monotonic() - t0))
                if len(estops) < 10:
                    t0 = time.monotonic()
                    try:
                        code = httpx.post(f"{served.url}/api/estop", timeout=30).status_code
                    except httpx.HTTPError as err:
                        code = type(err).__name__
                    estops.append((code, time.monotonic() - t0))
        finally:
            counts = json.loads(attack.communicate(timeout=ATTACK_S + 90)[0] or "{}")
    worst_h = max(t for _, t in health)
    worst_e = max(t for _, t in estops)
    print(f"{CLIENTS} export clients: answers {counts}; health {len(health)} polls, worst {worst_h * 1000:.0f} ms, "
          f"statuses {sorted({c for c, _ in health}, key=str)}; e-stop {len(estops)} presses, worst {worst_e * 1000:.0f} ms, "
          f"statuses {sorted({c for c, _ in estops}, key=str)}")
    assert counts.get("503", 0) > 0  # the heavy reads beyond two were refused
    assert all(c == 200 for c, _ in health) and worst_h < HEALTH_BOUND_S
    assert all(c == 200 for c, _ in estops) and worst_e < ESTOP_BOUND_S


def test_a_refused_heavy_read_says_why_and_when_to_retry():
    from rig.api.heavy_reads import HeavyReads, heavy_kind

    assert heavy_kind({"type": "http", "method": "GET", "path": "/api/sweeps/3/export"}) == "export"
    assert heavy_kind({"type": "http", "method": "GET", "path": "/api/sweeps/3/points/0", "query_string": b"model=2"}) \
        == "re-simulation"
    assert heavy_kind({"type": "http", "method": "GET", "path": "/api/sweeps/3/points/0", "query_string": b""}) is None
    assert heavy_kind({"type": "http", "method": "GET", "path": "/api/health"}) is None

    import asyncio

    sent: list[dict] = []

    async def run():
        gate = asyncio.Event()

        async def app(scope, receive, send):
            await gate.wait()

        async def send(msg):
            sent.append(msg)

        mw = HeavyReads(app, limit=2)
        scope = {"type": "http", "method": "GET", "path": "/api/sweeps/1/export"}
        held = [asyncio.create_task(mw(scope, None, send)) for _ in range(2)]
        await asyncio.sleep(0)
        await mw(scope, None, send)  # the third: refused at once
        gate.set()
        await asyncio.gather(*held)
        return mw

    mw = asyncio.run(run())
    assert sent[0]["status"] == 503 and (b"retry-after", b"2") in sent[0]["headers"]
    assert b"the most this service runs at once" in sent[1]["body"]
    assert mw.running == 0 and mw.refused == 1
