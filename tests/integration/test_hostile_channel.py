"""Hostile clients of the rig process's two unix sockets (rig.sweep.channel), same uid, no token.

Before the fix: one client trickling into the e-stop socket made every e-stop of the API a 503
(the server's one thread read it with a per-recv timeout, which trickled bytes renew); 2,000
held connections to the command socket made 2,011 threads; a 60 MB partial line was read into
memory. Each attack runs in a process of its own, bounded in count and time; the servers run in
this process, whose threads are counted.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time

import pytest

from rig.api.channel import RigChannel, socket_dir
from rig.protocol import wire
from rig.protocol.channel import COMMANDS, ESTOP, RemoteInvalid, RigUnavailable
from rig.sweep.channel import COMMAND_PENDING, COMMAND_THREADS, ESTOP_READ_S, MAX_CALL_BYTES, CommandServer, EstopServer

pytestmark = pytest.mark.timeout(180)

ESTOP_BOUND_S = 1.0  # the API's e-stop budget over the socket (RigChannel.estop's timeout)

ATTACK = r'''
import os, resource, socket, sys, time
mode, path, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
t_end = time.monotonic() + seconds
if mode == "trickle":  # one byte every 20 ms, never a newline; reconnect whenever closed
    connects = 0
    while time.monotonic() < t_end:
        s = socket.socket(socket.AF_UNIX)
        s.connect(path)
        connects += 1
        try:
            while time.monotonic() < t_end:
                s.send(b"{")
                time.sleep(0.02)
        except OSError:
            pass
        s.close()
    print(connects, flush=True)
elif mode == "hold":  # N connections held open, nothing sent
    n = int(sys.argv[4])
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, n + 100), hard))
    held = []
    while len(held) < n and time.monotonic() < t_end:
        s = socket.socket(socket.AF_UNIX)
        s.settimeout(2)
        try:
            s.connect(path)
        except BlockingIOError:  # the backlog is full for a moment: again, after the server accepted
            s.close()
            time.sleep(0.001)
            continue
        except OSError:
            s.close()
            continue
        held.append(s)
    print(len(held), flush=True)
    sys.stdin.readline()
elif mode == "huge":  # a line of up to 60 MB, no newline, as fast as the server takes it
    s = socket.socket(socket.AF_UNIX)
    s.connect(path)
    s.settimeout(5)
    block, sent = b"x" * 65536, 0
    try:
        while sent < 60 * 1024 * 1024 and time.monotonic() < t_end:
            sent += s.send(block)
    except OSError:
        pass
    try:
        reply = s.recv(65536).decode(errors="replace")
    except OSError as err:
        reply = repr(err)
    print(sent, flush=True)
    print(reply.strip(), flush=True)
'''


def _attack(mode: str, path, seconds: float, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", ATTACK, mode, str(path), str(seconds), *map(str, extra)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


class Rig:
    def __init__(self):
        self.estops = 0
        self.calls = 0

    def handle(self, command):
        self.calls += 1
        return {"op": command.op}

    def estop_now(self):
        self.estops += 1
        return wire.EstopResult(estop=True, aborted_sweep=None)

    def estop_after(self, result):
        pass


@pytest.fixture
def served():
    d = socket_dir()
    rig = Rig()
    commands = CommandServer(d / COMMANDS, rig.handle).start()
    estop = EstopServer(d / ESTOP, rig.estop_now, rig.estop_after).start()
    yield rig, RigChannel(d), commands, estop
    commands.close()
    estop.close()
    shutil.rmtree(d, ignore_errors=True)


def _timed_estop(channel: RigChannel) -> tuple[float, str | None]:
    t0 = time.monotonic()
    try:
        channel.estop(timeout=ESTOP_BOUND_S)
        return time.monotonic() - t0, None
    except RigUnavailable as err:
        return time.monotonic() - t0, str(err)


def test_a_trickling_client_of_the_estop_socket_holds_no_estop(served):
    rig, channel, _, estop = served
    attackers = [_attack("trickle", channel.estop_path, 6) for _ in range(3)]
    try:
        time.sleep(0.5)  # the tricklers are in
        presses = [_timed_estop(channel) for _ in range(10)]
    finally:
        connects = [int(a.communicate(timeout=30)[0] or 0) for a in attackers]
    worst = max(t for t, _ in presses)
    failed = [e for _, e in presses if e]
    assert failed == [], (len(failed), failed[:1])  # before: every one "no answer within 1 s"
    print(f"\n3 tricklers ({connects} connects): 10 e-stops, worst {worst * 1000:.0f} ms, "
          f"failed {sum(1 for _, e in presses if e)}; timed out by the server {estop.lines.timed_out}")
    assert worst < ESTOP_BOUND_S and rig.estops == 10
    assert estop.lines.timed_out >= 3  # each trickler was closed by the total deadline (0.5 s), and reconnected
    assert sum(connects) >= 3 * 2  # so each had to reconnect: no connection outlived ESTOP_READ_S by much
    assert ESTOP_READ_S <= 0.5


def test_held_connections_make_no_threads_and_leave_both_sockets_served(served):
    rig, channel, commands, _ = served
    before = _threads()
    attack = _attack("hold", channel.commands_path, 30, 2000)
    peak = before
    try:
        out = attack.stdout.readline()
        held = int(out or 0)
        for _ in range(20):
            peak = max(peak, _threads())
            time.sleep(0.02)
        t0 = time.monotonic()
        answers = [channel.call(wire.ResetPlc(), timeout=5) for _ in range(10)]
        t_calls = time.monotonic() - t0
        presses = [_timed_estop(channel) for _ in range(5)]
        peak = max(peak, _threads())
        # before: a thread per held connection (2,011 for 2,000)
        assert peak <= before + COMMAND_THREADS, f"{held} held connections: {before} threads before, {peak} during"
        pending = commands.lines.pending
    finally:
        attack.stdin.close()
        attack.wait(30)
    print(f"\n{held} held connections: threads {before} before, peak {peak}; unfinished lines kept "
          f"{pending} (cap {COMMAND_PENDING}), dropped {commands.lines.dropped}; 10 calls in "
          f"{t_calls * 1000:.0f} ms; e-stops worst {max(t for t, _ in presses) * 1000:.0f} ms")
    assert held == 2000
    assert answers == [{"op": "reset"}] * 10
    assert [e for _, e in presses if e] == [] and max(t for t, _ in presses) < ESTOP_BOUND_S
    assert pending <= COMMAND_PENDING


def test_a_huge_partial_line_is_refused_at_the_bound_naming_it(served):
    _rig, channel, commands, _ = served
    attack = _attack("huge", channel.commands_path, 30)
    out, _ = attack.communicate(timeout=60)
    sent_text, reply = (out.splitlines() + ["0", ""])[:2]
    sent = int(sent_text)
    print(f"\na 60 MB line: the server took {sent / 1e6:.2f} MB before it closed the connection; reply {reply[:160]!r}")
    # what the server read is at most the bound; the rest sat in the socket buffers (a few MB at most)
    assert sent < MAX_CALL_BYTES + 8 * 1024 * 1024  # before: all 60 MB
    assert commands.lines.too_long == 1
    assert f"longer than {MAX_CALL_BYTES} bytes" in reply
    assert channel.call(wire.ResetPlc()) == {"op": "reset"}  # the socket serves on


def test_a_call_that_never_ends_its_line_gets_a_refusal_within_the_deadline(served):
    _rig, channel, commands, _ = served
    commands.lines.read_s = 0.3  # read at each accept: the next connection gets it
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(channel.commands_path))
        s.sendall(b'{"command": ')
        s.settimeout(5)
        t0 = time.monotonic()
        reply = wire.Reply.model_validate_json(s.makefile("rb").readline())
        took = time.monotonic() - t0
    assert not reply.ok and "no complete line within 0.3 s" in reply.error.message
    assert took < 2.0


def test_a_peer_of_another_uid_is_refused_and_logged(served, caplog):
    _rig, channel, commands, estop = served
    commands.lines.uid = os.getuid() + 1  # as if this process were another user's
    with caplog.at_level("WARNING", logger="rig.sweep.channel"):
        with pytest.raises(RemoteInvalid, match="serves only uid"):
            channel.call(wire.ResetPlc())
    assert commands.lines.refused_peers == 1
    assert any("refused a connection from uid" in r.getMessage() for r in caplog.records)
    assert channel.estop(timeout=ESTOP_BOUND_S).estop  # the e-stop socket checks its own peers: ours


SYSTEM_PYTHON = "/usr/bin/python3"  # one that uid 65534 may run (this venv may sit in root's home)


@pytest.mark.skipif(os.getuid() != 0 or not os.access(SYSTEM_PYTHON, os.X_OK), reason="needs root to connect as another uid")
def test_a_real_peer_of_another_uid_is_refused(served):
    _rig, channel, commands, _ = served
    os.chmod(channel.directory, 0o755)  # only for this test: let another uid reach the socket
    os.chmod(channel.commands_path, 0o777)
    code = ("import socket, sys; s = socket.socket(socket.AF_UNIX); s.connect(sys.argv[1]); "
            "s.settimeout(5); print(s.recv(4096).decode())")
    out = subprocess.run([SYSTEM_PYTHON, "-c", code, str(channel.commands_path)], capture_output=True, text=True,
                         timeout=30, user=65534, cwd="/")
    assert "serves only uid" in out.stdout, out
    assert commands.lines.refused_peers == 1


def test_the_apis_estop_never_blocks_its_event_loop(tmp_path):
    """A rig process that accepts the e-stop's connection and never answers: the API's e-stop
    (RigChannel.estop_async) gives up within its 1 s budget while the loop goes on turning."""
    d = socket_dir()
    srv = socket.socket(socket.AF_UNIX)
    srv.bind(str(d / ESTOP))
    srv.listen(8)
    held: list[socket.socket] = []
    stop = threading.Event()

    def silent():
        srv.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                continue

    t = threading.Thread(target=silent, daemon=True)
    t.start()

    async def run():
        gaps, last = [], time.monotonic()

        async def tick():
            nonlocal last
            while True:
                await asyncio.sleep(0.01)
                now = time.monotonic()
                gaps.append(now - last)
                last = now

        ticker = asyncio.create_task(tick())
        t0 = time.monotonic()
        with pytest.raises(RigUnavailable, match="no answer from the rig process within 1 s"):
            await RigChannel(d).estop_async(timeout=1.0)
        took = time.monotonic() - t0
        ticker.cancel()
        return took, max(gaps)

    try:
        took, worst_gap = asyncio.run(run())
    finally:
        stop.set()
        t.join(5)
        srv.close()
        for c in held:
            c.close()
        shutil.rmtree(d, ignore_errors=True)
    print(f"\nsilent rig process: the e-stop gave up after {took * 1000:.0f} ms; the loop's largest gap {worst_gap * 1000:.0f} ms")
    assert 0.9 < took < 1.5
    assert worst_gap < 0.5  # blocking, it was the whole second


def test_apis_estop_is_served_while_a_client_trickles_into_the_rig_process(tmp_path):
    """End to end: ``rig serve``; a same-uid client trickles into its e-stop socket; every
    ``POST /api/estop`` still answers 200 within the bound (before: every one a 503 after ~0.93 s)."""
    import httpx

    from tests.serve_rig import rig_serve, wait_ready

    with rig_serve(tmp_path) as s:
        wait_ready(s)
        import tempfile
        from pathlib import Path

        dirs = [p for p in Path(tempfile.gettempdir()).glob("rig-channel-*")
                if (p / "owner.json").exists() and json.loads((p / "owner.json").read_text()).get("pid") == s.proc.pid]
        assert len(dirs) == 1, dirs
        attackers = [_attack("trickle", dirs[0] / ESTOP, 8) for _ in range(2)]
        try:
            time.sleep(0.5)
            results = []
            for _ in range(8):
                t0 = time.monotonic()
                r = httpx.post(f"{s.url}/api/estop", timeout=5)
                results.append((r.status_code, time.monotonic() - t0))
        finally:
            for a in attackers:
                a.communicate(timeout=30)
    print(f"\n/api/estop under 2 tricklers: {[(c, round(t * 1000)) for c, t in results]} (status, ms)")
    assert [c for c, _ in results] == [200] * 8
    assert max(t for _, t in results) < ESTOP_BOUND_S
