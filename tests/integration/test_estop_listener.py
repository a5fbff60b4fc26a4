"""The e-stop's own HTTP listener in the rig process (rig.sweep.estop_http, issue 14).

What reached the PLC is read from the emulated PLC itself (its log of writes to the e-stop word),
not from the service. No wall-clock limits: every wait is for a condition, bounded in seconds."""

from __future__ import annotations

import threading
import time

import httpx
import pytest

from rig.plc import interface as I
from tests.stack import TOKEN, rig_stack


def estop_writes(emu) -> int:
    return sum(1 for w in emu.control_writes() if w.start == I.CTL_ESTOP)


def listener_url(st) -> str:
    port = st.service.rig_status()["estop_listener"]["port"]
    assert port, "the e-stop listener is not listening"
    return f"http://127.0.0.1:{port}/estop"


def press(st, token: str | None = TOKEN, **headers) -> httpx.Response:
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    return httpx.post(listener_url(st), headers=headers, timeout=10)


@pytest.fixture
def stack(tmp_path):
    with rig_stack(tmp_path) as st:  # the stack's listener takes a free port
        yield st


class BlockedLoop:
    """Holds the API's event loop in a callback until released: nothing of the API runs meanwhile."""

    def __init__(self, server):
        self.loop = server.servers[0].get_loop()
        self.entered, self.release = threading.Event(), threading.Event()

    def __enter__(self):
        def hold():
            self.entered.set()
            self.release.wait(30)

        self.loop.call_soon_threadsafe(hold)
        assert self.entered.wait(10), "the API's event loop did not run the blocking callback"
        return self

    def __exit__(self, *exc):
        self.release.set()


def test_the_estop_reaches_the_plc_while_the_api_loop_is_blocked(stack):
    url = listener_url(stack)  # asked before the loop is blocked
    before = estop_writes(stack.emulator)
    with BlockedLoop(stack.server):
        # the API cannot answer now: its health call does not come back while the loop is held
        api_answered = threading.Event()

        def ask_api():
            try:
                httpx.get(f"{stack.url}/api/health", timeout=20)
            finally:
                api_answered.set()

        threading.Thread(target=ask_api, daemon=True).start()
        r = httpx.post(url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
        assert r.status_code == 200, r.text
        assert r.json()["estop"] is True
        assert estop_writes(stack.emulator) > before  # the PLC got the e-stop word
        assert not api_answered.is_set()  # ... while the API's loop was still held
    assert api_answered.wait(20)
    deadline = time.monotonic() + 10
    while not stack.emulator.status().estop_active and time.monotonic() < deadline:
        time.sleep(0.02)
    assert stack.emulator.status().estop_active


@pytest.mark.parametrize("token", [None, "wrong-token-123456", TOKEN + "x"])
def test_without_the_token_it_is_refused_and_nothing_is_written(stack, token):
    before = estop_writes(stack.emulator)
    r = press(stack, token)
    assert r.status_code == 401
    assert "token" in r.json()["detail"]
    assert estop_writes(stack.emulator) == before
    # /api/estop still needs no token
    assert stack.http.post("/api/estop").status_code == 200
    assert estop_writes(stack.emulator) > before


def test_a_rotation_is_honoured_at_once(stack):
    r = stack.post("/api/token/rotate", {"token": "rotated-token-98765"})
    assert r.status_code == 200
    assert press(stack, TOKEN).status_code == 401  # the old token, refused as soon as the rotation answered
    before = estop_writes(stack.emulator)
    assert press(stack, "rotated-token-98765").status_code == 200
    assert estop_writes(stack.emulator) > before


def test_browsers_only_the_dashboards_origin_with_cors(stack):
    dashboard = stack.url  # http://127.0.0.1:<api port>
    pre = httpx.options(listener_url(stack), headers={"Origin": dashboard, "Access-Control-Request-Method": "POST",
                                                      "Access-Control-Request-Headers": "authorization"})
    assert pre.status_code == 204
    assert pre.headers["access-control-allow-origin"] == dashboard
    assert "authorization" in pre.headers["access-control-allow-headers"].lower()
    ok = press(stack, Origin=dashboard)
    assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == dashboard
    before = estop_writes(stack.emulator)
    foreign = press(stack, Origin="http://evil.example")
    assert foreign.status_code == 403 and "access-control-allow-origin" not in foreign.headers
    assert estop_writes(stack.emulator) == before
    # the dashboard's page may connect to the listener (CSP connect-src), and to nothing else
    csp = stack.http.get("/").headers["content-security-policy"]
    port = stack.service.known_estop_port()
    assert f"connect-src 'self' http://127.0.0.1:{port};" in csp


def test_other_paths_methods_and_a_slow_client(stack):
    base = listener_url(stack).removesuffix("/estop")
    assert httpx.post(base + "/api/estop", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 404
    assert httpx.get(base + "/estop").status_code == 405
    # a client that never finishes its head holds nothing: an e-stop beside it is answered
    import socket

    host, port = "127.0.0.1", int(base.rsplit(":", 1)[1])
    with socket.create_connection((host, port)) as slow:
        slow.sendall(b"POST /estop HTTP/1.1\r\nHost: x\r\n")
        assert press(stack).status_code == 200
        slow.settimeout(10)
        assert slow.recv(200).startswith(b"HTTP/1.1 400")  # cut off after its head deadline


def test_in_rig_serves_layout_a_restarted_rig_process_knows_the_token(tmp_path):
    with rig_stack(tmp_path, rig_process=True) as st:
        sup = st.service.supervisor
        health = st.http.get("/api/health").json()
        assert health["estop_listener"]["port"] == sup.estop_port and not health["estop_listener"]["error"]
        assert st.post("/api/token/rotate", {"token": "rotated-token-24680"}).status_code == 200
        old = sup.pid
        import os
        import signal

        os.kill(old, signal.SIGKILL)
        assert sup.wait_restarted(old, 120)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the new rig process answers status
            listener = st.service.rig_status()["estop_listener"]
            if listener and listener["port"] == sup.estop_port:
                break
            time.sleep(0.1)
        url = f"http://127.0.0.1:{sup.estop_port}/estop"
        assert httpx.post(url, headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 401
        before = estop_writes(st.emulator)
        r = httpx.post(url, headers={"Authorization": "Bearer rotated-token-24680"}, timeout=10)
        assert r.status_code == 200, r.text
        assert estop_writes(st.emulator) > before


def test_blocked_loop_helper_really_blocks(stack):
    """The helper of the first test holds the loop: an API call waits until it is released."""
    done = threading.Event()
    with BlockedLoop(stack.server):
        threading.Thread(target=lambda: (httpx.get(f"{stack.url}/api/health", timeout=20), done.set()), daemon=True).start()
        assert not done.wait(0.5)
    assert done.wait(20)



def test_a_write_refused_for_busy_links_is_tried_again(stack, monkeypatch):
    from rig.plc.errors import PlcConnectionError

    driver = stack.rig.runner.driver
    real, refused = driver.estop, []

    def busy_once():
        if not refused:
            refused.append(1)
            raise PlcConnectionError("e-stop could not be delivered (safety: busy; main: busy)")
        return real()

    monkeypatch.setattr(driver, "estop", busy_once)
    before = estop_writes(stack.emulator)
    r = press(stack)
    assert r.status_code == 200, r.text
    assert refused == [1] and estop_writes(stack.emulator) > before
