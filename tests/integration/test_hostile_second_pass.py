"""Issue 25, the second adversarial pass, as regression tests against ``rig serve`` on the
emulated rig (tests/serve_rig.py). What reached the PLC is read from the emulated PLC itself.
Only loopback addresses; every loop is bounded."""

from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx

from rig.sim.testing import wait_until
from tests.floods import HOLD_SCRIPT
from tests.serve_rig import AUTH, raw_request, rig_serve, wait_ready
from tests.stack import TOKEN

BAD_ORIGIN = "http://["


def estop_active(s) -> bool:
    return bool(s.emu.status().estop_active)


def reset(s) -> None:
    r = httpx.post(f"{s.url}/api/reset", headers=AUTH, timeout=30)
    assert r.status_code == 200, r.text
    wait_until(lambda: not estop_active(s), 20, 0.05, "the e-stop cleared by the reset")


# ---------------------------------------------------------------- 25.1: one header killed the listener

def test_a_malformed_origin_is_refused_and_ends_nothing(tmp_path):
    with rig_serve(tmp_path) as s:
        wait_ready(s)
        head = f"POST /estop HTTP/1.1\r\nHost: x\r\nOrigin: {BAD_ORIGIN}\r\n\r\n".encode()
        for _ in range(3):  # the first used to kill the listener's thread for good
            answer = raw_request(s.estop_port, head)
            assert answer.startswith(b"HTTP/1.1 400"), answer[:200]
            assert b"Origin header is not a URL" in answer
        assert not estop_active(s)
        r = httpx.post(s.estop_url, headers=AUTH, timeout=10)
        assert r.status_code == 200, r.text
        wait_until(lambda: estop_active(s), 10, 0.02, "the PLC's e-stop")
        lst = s.health()["estop_listener"]
        assert lst["error"] is None and lst["restarts"] == 0
        reset(s)
        # the API: 400, never 500, on the e-stop and on every POST; nothing acted
        r = httpx.post(f"{s.url}/api/estop", headers={"Origin": BAD_ORIGIN}, timeout=10)
        assert r.status_code == 400 and "Origin header is not a URL" in r.json()["detail"], r.text
        for path, body in (("/api/reset", None), ("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [40]}),
                           ("/api/token/rotate", {"token": "never-used-token-1"})):
            r = httpx.post(f"{s.url}{path}", json=body, headers={**AUTH, "Origin": BAD_ORIGIN}, timeout=10)
            assert r.status_code == 400, (path, r.status_code, r.text)
        assert not estop_active(s)
        assert httpx.get(f"{s.url}/api/sweeps", timeout=10).json() == []
        assert httpx.post(s.estop_url, headers=AUTH, timeout=10).status_code == 200  # the token was not rotated


# ---------------------------------------------------------------- 25.2: connection exhaustion



class HeadHolders:
    """``n`` connections to ``port``, each holding an unfinished request head and reopened as
    soon as the server closes it (the attack of issue 25.2). In a process of their own, so that
    they do not starve the emulated PLC of this process."""

    def __init__(self, port: int, n: int, for_s: float = 240):
        self.proc = subprocess.Popen([sys.executable, "-c", HOLD_SCRIPT, str(port), str(n), str(for_s),
                                      b"POST /estop HTTP/1.1\r\nHost: x\r\n".hex()],
                                     stdout=subprocess.PIPE, text=True)

    def wait_held(self, timeout: float = 60) -> None:
        got: list[str] = []
        t = threading.Thread(target=lambda: got.append(self.proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        t.start()
        t.join(timeout)
        assert got and got[0].startswith("held"), f"the holders did not open their connections: {got}"

    def close(self) -> str:
        self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate(timeout=10)
        return out


def test_held_request_heads_never_lock_the_estop_out(tmp_path):
    with rig_serve(tmp_path) as s:
        wait_ready(s)
        holders = HeadHolders(s.estop_port, 66)  # two over the listener's cap of 64
        try:
            holders.wait_held()
            outcomes = []
            for _ in range(24):
                try:
                    r = httpx.post(s.estop_url, headers=AUTH, timeout=5)
                    outcomes.append(r.status_code if r.status_code == 200 else (r.status_code, r.text[:200]))
                except httpx.HTTPError as err:
                    outcomes.append(repr(err))
            assert outcomes == [200] * 24, f"e-stops while 66 heads were held: {outcomes}"
            wait_until(lambda: estop_active(s), 10, 0.02, "the PLC's e-stop")
            assert s.health()["estop_listener"]["evicted"] > 0
        finally:
            holders.close()


def _open_stream(port: int) -> tuple[socket.socket, bytes]:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.sendall(f"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    head = b""
    while b"\r\n" not in head:
        chunk = sock.recv(4096)
        if not chunk:
            break
        head += chunk
    return sock, head


def test_event_streams_leave_a_reserve_for_the_api_estop(tmp_path):
    cap = 64  # [service] max_connections, in this one API process
    with rig_serve(tmp_path, service={"max_connections": cap}) as s:
        wait_ready(s)
        socks, statuses = [], []
        try:
            for _ in range(cap + 16):  # more streams than the cap
                try:
                    sock, head = _open_stream(s.port)
                except OSError:
                    statuses.append(None)  # closed by the server (today's code, past the cap)
                    continue
                socks.append(sock)
                statuses.append(head.split(b" ", 2)[1] if head.startswith(b"HTTP/1.1 ") else None)
            streaming = statuses.count(b"200")
            assert 0 < streaming <= cap - 8, statuses  # a reserve of at least 8 stays
            assert statuses.count(b"503") == len(statuses) - streaming, statuses
            for _ in range(5):  # the e-stop without token, and health, still get through
                r = httpx.post(f"{s.url}/api/estop", timeout=10)
                assert r.status_code == 200, r.text
                assert httpx.get(f"{s.url}/api/health", timeout=10).status_code == 200
            wait_until(lambda: estop_active(s), 10, 0.02, "the PLC's e-stop")
        finally:
            for sock in socks:
                sock.close()


# ---------------------------------------------------------------- 25.3: `localhost` leads to [::1]

def test_localhost_and_v6_loopback_are_not_names_of_a_service_on_127_0_0_1(tmp_path):
    with rig_serve(tmp_path) as s:
        wait_ready(s)
        for host in (f"localhost:{s.port}", f"[::1]:{s.port}"):
            r = httpx.get(f"{s.url}/api/health", headers={"Host": host}, timeout=10)
            assert r.status_code == 400 and "DNS rebinding" in r.text, (host, r.text)
            r = httpx.post(f"{s.url}/api/reset", headers={**AUTH, "Origin": f"http://{host}"}, timeout=10)
            assert r.status_code in (400, 403), (host, r.status_code)
        # a page of http://localhost:PORT (which may be another user's server on [::1]) may not e-stop
        # through the listener with the token either
        r = httpx.post(s.estop_url, headers={**AUTH, "Origin": f"http://localhost:{s.port}"}, timeout=10)
        assert r.status_code == 403
        assert not estop_active(s)
        r = httpx.post(s.estop_url, headers={**AUTH, "Origin": f"http://127.0.0.1:{s.port}"}, timeout=10)
        assert r.status_code == 200 and r.headers["access-control-allow-origin"] == f"http://127.0.0.1:{s.port}"


# ---------------------------------------------------------------- 25.4: the e-stop port squatted

def _try_squat(port: int) -> socket.socket | None:
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(("127.0.0.1", port))
        sock.listen(8)
        return sock
    except OSError as err:
        sock.close()
        assert err.errno == errno.EADDRINUSE, err
        return None


def test_the_estop_port_cannot_be_taken_while_the_rig_process_restarts(tmp_path):
    with rig_serve(tmp_path) as s:
        first = wait_ready(s)["rig_process"]["pid"]
        os.kill(first, signal.SIGKILL)
        squatted, tries = None, 0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # as another user would: bind the port the moment it is free
            squatted = _try_squat(s.estop_port)
            tries += 1
            if squatted is not None:
                break
            h = s.health() if tries % 50 == 0 else None
            if h is not None and h["rig_process"]["pid"] not in (None, first) and h["plc"].get("connected"):
                break
        try:
            assert squatted is None, f"another program took the e-stop port after a SIGKILL (try {tries})"
        finally:
            if squatted is not None:
                squatted.close()
        h = wait_ready(s)
        assert h["rig_process"]["pid"] != first
        assert httpx.post(s.estop_url, headers=AUTH, timeout=10).status_code == 200
        wait_until(lambda: estop_active(s), 10, 0.02, "the PLC's e-stop")


def test_a_taken_estop_port_refuses_the_start_naming_the_option(tmp_path):
    """A port someone else holds before `rig serve` starts: it refuses to start (exit 2, the option
    named, issue 24) rather than run a rig without its e-stop listener. Once started, `rig serve`
    holds the port itself and hands it to every rig process it starts, so a restart cannot lose it
    (test_the_estop_port_cannot_be_taken_while_the_rig_process_restarts)."""
    from tests.stack import free_port

    port = free_port()
    squatter = _try_squat(port)
    assert squatter is not None
    try:
        with rig_serve(tmp_path, estop_port=port, wait_up=False) as s:
            rc = s.proc.wait(120)
            log = s.log.read_text()
            assert rc == 2, log
            assert f"estop_port {port}" in log and "already in use" in log and "Traceback" not in log
    finally:
        squatter.close()


# ---------------------------------------------------------------- 25.8: rotation as compare-and-swap

def test_concurrent_rotations_over_two_workers_give_one_200_and_409s(tmp_path):
    with rig_serve(tmp_path, workers=2) as s:
        wait_ready(s)
        n = 6
        start = threading.Barrier(n)
        got: dict[int, int] = {}

        def rotate(i):
            with httpx.Client(base_url=s.url, timeout=30) as c:  # a connection of its own: any worker
                start.wait(30)
                got[i] = c.post("/api/token/rotate", json={"token": f"rotated-{i}-abcdefgh"}, headers=AUTH).status_code

        threads = [threading.Thread(target=rotate, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert sorted(got.values()) == [200] + [409] * (n - 1), got
        winner = next(i for i, code in got.items() if code == 200)
        new = {"Authorization": f"Bearer rotated-{winner}-abcdefgh"}
        for _ in range(20):  # fresh connections reach both workers: the winner's token works on each
            assert httpx.post(f"{s.url}/api/sweeps/999999/pause", headers=new, timeout=10).status_code == 409
            assert httpx.post(f"{s.url}/api/sweeps/999999/pause", headers=AUTH, timeout=10).status_code == 401
        for i in got:
            if i != winner:
                bad = {"Authorization": f"Bearer rotated-{i}-abcdefgh"}
                assert httpx.post(s.estop_url, headers=bad, timeout=10).status_code == 401
        assert httpx.post(s.estop_url, headers=new, timeout=10).status_code == 200


# ---------------------------------------------------------------- the channel directory of a SIGKILLed service

def _channel_dirs() -> set:
    import tempfile
    from pathlib import Path

    return set(Path(tempfile.gettempdir()).glob("rig-channel-*"))


def test_a_sigkilled_services_channel_directory_is_salted_and_removed_on_the_next_start(tmp_path):
    import hashlib
    import json

    before = _channel_dirs()
    with rig_serve(tmp_path / "a") as s:
        wait_ready(s)
        def ours(d):  # other services of this machine make channel directories too
            try:
                return json.loads((d / "owner.json").read_text())["pid"] == s.proc.pid
            except (OSError, ValueError, KeyError):
                pass
            try:  # a directory without owner file (the code before issue 25): its record's plain hash
                return json.loads((d / "token.json").read_text())["sha256"] == hashlib.sha256(TOKEN.encode()).hexdigest()
            except (OSError, ValueError, KeyError):
                return False
        mine = [d for d in _channel_dirs() - before if ours(d)]
        assert len(mine) == 1, mine
        record = json.loads((mine[0] / "token.json").read_text())
        assert record["sha256"] != hashlib.sha256(TOKEN.encode()).hexdigest()  # salted
        rig_pid = s.health()["rig_process"]["pid"]
        s.proc.kill()
        s.proc.wait(10)
        wait_until(lambda: not os.path.exists(f"/proc/{rig_pid}") or
                   open(f"/proc/{rig_pid}/status").read().find("State:\tZ") >= 0, 20, 0.05, "the rig process gone")
    assert mine[0].exists()  # a SIGKILL cleans nothing up
    with rig_serve(tmp_path / "b") as s:
        wait_ready(s)
        assert not mine[0].exists(), "the stale channel directory (with its token record) was left behind"
