"""A cookie bomb does not stop the e-stop: ~156 KB of cookies that any page on 127.0.0.1 can set
(cookies ignore the port) are sent by the browser with the requests it makes of its own accord.
Before, that head was over ``max_header_bytes`` and h11 answered 400 to ``POST /api/estop`` and
``GET /api/health``; the service's own server (``rig.api.connections.server_config``) now drops
the Cookie lines as they arrive (the dashboard's own fetches send none:
tests/unit/test_dashboard_sends_no_cookies.py).
"""

from __future__ import annotations

import threading
import time

import httpx
import pytest

from rig.api.connections import server_config
from rig.api.server import RigServer
from tests.stack import free_port, rig_stack

pytestmark = pytest.mark.timeout(120)

BOMB = "; ".join(f"c{i:03d}={'x' * 4000}" for i in range(39))  # 156 KB


@pytest.fixture()
def served(tmp_path):
    """The test stack's app behind the service's own uvicorn config (the guarded protocol, the head limit)."""
    port = free_port()
    with rig_stack(tmp_path, service_settings={"allowed_hosts": [f"127.0.0.1:{port}"]}) as st:
        server = RigServer(server_config(st.app, "127.0.0.1", port, st.settings.service), bus=st.service.bus)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 20
        while not server.started:
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.02)
        try:
            yield st, f"http://127.0.0.1:{port}"
        finally:
            server.should_exit = True
            thread.join(10)


def test_a_cookie_bombed_estop_and_health_are_answered(served):
    st, url = served
    assert len(BOMB) > 150_000 > st.settings.service.max_header_bytes
    headers = {"Cookie": BOMB, "Content-Type": "application/json"}
    with httpx.Client(base_url=url, timeout=10) as http:
        health = http.get("/api/health", headers=headers)
        assert health.status_code == 200, health.text
        r = http.post("/api/estop", headers=headers)
        assert r.status_code == 200, r.text
        deadline = time.monotonic() + 5
        while not st.emulator.status().estop_active:
            assert time.monotonic() < deadline, "the PLC never saw the e-stop"
            time.sleep(0.02)
        assert http.get("/api/health", headers=headers).json()["plc"]["estop_active"] is True
        # the same connection goes on: the next head is filtered too (keep-alive)
        assert http.get("/api/health", headers={"Cookie": BOMB}).status_code == 200
