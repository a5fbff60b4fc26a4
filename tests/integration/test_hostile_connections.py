"""Connection exhaustion (issue 15, item 5): ``rig serve`` with a low open-file limit, flooded with
more idle and slowloris connections than it has descriptors, must still answer health and the
e-stop within a bound, and the PLC must see the e-stop; the server itself closes the idle and
slowloris connections.

Before the fix, 1100 idle connections against ``ulimit -n 1024`` made health and the e-stop
time out at 5 s (``OSError: [Errno 24] Too many open files``), and slowloris clients were never
closed. The service runs in a process of its own here, with its soft *and hard* limit lowered
(``resource.setrlimit``), so it cannot raise the limit back at start.
"""

from __future__ import annotations

import os
import resource
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest

from rig.sim.emulator import EmulatedPlc
from tests.stack import free_port

pytestmark = pytest.mark.timeout(240)

NOFILE = 256  # the service's open-file limit in this test
IDLE = 400  # connections that send nothing
SLOW = 100  # slowloris: a request head that never ends, one byte every 0.3 s
HEADER_TIMEOUT_S = 2.0
BOUND_S = 5.0  # health and the e-stop must answer within this under the flood (before the fix: never, while it lasted)
TOKEN = "flood-test-token-123"

SERVE = ("import resource, sys; resource.setrlimit(resource.RLIMIT_NOFILE, ({n}, {n})); "
         "from rig.cli import main; sys.exit(main(sys.argv[1:]))")


def _open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


@pytest.fixture()
def flood_server(tmp_path):
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = IDLE + SLOW + 200
    if soft < need:  # this process holds the flood's client ends
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(need, hard), hard))
    emu = EmulatedPlc(export_dir=tmp_path / "exports").start()
    port = free_port()
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f"[service]\nheader_timeout_s = {HEADER_TIMEOUT_S}\nkeep_alive_timeout_s = 1\n"
                   f'export_root = "{tmp_path / "sweeps"}"\n')
    log = open(tmp_path / "serve.log", "w+")
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVE.format(n=NOFILE), "serve", "--config", str(cfg), "--port", str(port),
         "--db", str(tmp_path / "rig.db"), "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"],
        env={**os.environ, "RIG_API_TOKEN": TOKEN}, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, f"rig serve exited: {(tmp_path / 'serve.log').read_text()[-2000:]}"
            try:
                if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "rig serve did not come up"
            time.sleep(0.2)
        yield port, emu, proc, tmp_path / "serve.log"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        emu.stop()
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def _connect_many(port: int, n: int) -> list[socket.socket]:
    out = []
    for _ in range(n):
        try:
            out.append(socket.create_connection(("127.0.0.1", port), timeout=1.0))
        except OSError:
            pass  # the listen queue is full: the server is shedding, which is fine
    return out


def _is_closed(s: socket.socket) -> bool:
    s.setblocking(False)
    try:
        data = s.recv(1024)
        return data == b"" or data.startswith(b"HTTP/1.1 4")
    except BlockingIOError:
        return False
    except OSError:  # reset by the server
        return True


@pytest.mark.serial  # wall-clock bounds (e-stop, watchdog): decided alone, not under the suite's own load
def test_a_flood_of_idle_and_slowloris_connections_cannot_stop_health_or_the_estop(flood_server):
    port, emu, proc, log_path = flood_server
    emu.wait_cycles(3)
    assert not emu.program.estop_active
    base_fds = _open_fds(proc.pid)

    idle = _connect_many(port, IDLE)
    slow = _connect_many(port, SLOW)
    for s in slow:
        try:
            s.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-a: ".encode())
        except OSError:
            pass
    stop = threading.Event()

    def trickle():
        while not stop.wait(0.3):
            for s in slow:
                try:
                    s.send(b"a")
                except OSError:
                    pass

    t = threading.Thread(target=trickle, daemon=True)
    t.start()
    flooded_at = time.monotonic()
    try:
        assert len(idle) + len(slow) > NOFILE, "the flood did not exceed the service's open-file limit"
        peak_fds = _open_fds(proc.pid)

        t0 = time.monotonic()
        probe = socket.create_connection(("127.0.0.1", port), timeout=10)
        connect_s = time.monotonic() - t0
        probe.close()
        t0 = time.monotonic()
        r = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=10)
        health_s = time.monotonic() - t0
        assert r.status_code == 200
        t0 = time.monotonic()
        r = httpx.post(f"http://127.0.0.1:{port}/api/estop", timeout=10)
        estop_s = time.monotonic() - t0
        assert r.status_code == 200 and r.json()["estop"] is True, r.text
        emu.wait_cycles(3)
        assert emu.program.estop_active, "the PLC did not see the e-stop"
        print(f"\nflood: {len(idle)} idle + {len(slow)} slowloris connections against ulimit -n {NOFILE}; "
              f"service descriptors {base_fds} before, {peak_fds} during; TCP connect {connect_s * 1000:.0f} ms, "
              f"health {health_s * 1000:.0f} ms, "
              f"e-stop {estop_s * 1000:.0f} ms")
        assert health_s < BOUND_S and estop_s < BOUND_S

        # the server closes every idle and slowloris connection by itself: evicted at once, or at the
        # request-head deadline, which trickled bytes do not extend
        deadline = flooded_at + HEADER_TIMEOUT_S + 5.0
        open_ = list(idle + slow)
        while open_ and time.monotonic() < deadline:
            open_ = [s for s in open_ if not _is_closed(s)]
            time.sleep(0.2)
        assert not open_, f"{len(open_)} of {len(idle) + len(slow)} flood connections still open " \
                          f"{HEADER_TIMEOUT_S + 5.0:g} s after the flood began"
    finally:
        stop.set()
        t.join()
        for s in idle + slow:
            s.close()
    assert httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=10).status_code == 200
    log = log_path.read_text()
    assert "Too many open files" not in log and "Errno 24" not in log, log[-2000:]


def test_the_soft_open_file_limit_is_raised_at_start_where_allowed():
    """A process started with a soft limit of 256 under a hard one of 1024 serves with 1024."""
    code = ("import resource; resource.setrlimit(resource.RLIMIT_NOFILE, (256, 1024)); "
            "from rig.api.connections import raise_open_file_limit, connection_cap; "
            "n = raise_open_file_limit(); print(n, resource.getrlimit(resource.RLIMIT_NOFILE)[0], connection_cap(1024, n))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True).stdout.split()
    assert out[:2] == ["1024", "1024"]
    # the cap leaves room for the descriptors the service needs and four bursts of accepts, each
    # the listen backlog: an eighth of what the reserve leaves, (1024 - 64) // 8 = 120
    assert int(out[2]) == 1024 - 64 - 4 * 120
