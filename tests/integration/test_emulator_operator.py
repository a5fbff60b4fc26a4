"""`rig emulator` reads the person's actions on its stdin: an unknown line is answered on stderr,
and the end of stdin (or no stdin at all) leaves the emulated CPU serving."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.plc.client import PlcClient
from rig.plc.interface import Fault, State
from rig.sim.testing import wait_until
from tests.stack import free_port

pytestmark = pytest.mark.timeout(120)
RIG = Path(sys.executable).with_name("rig")


def _emulator(tmp_path: Path, stdin) -> tuple[subprocess.Popen, int]:
    port = free_port()
    proc = subprocess.Popen([str(RIG), "emulator", "--port", str(port), "--time-scale", "0"], cwd=tmp_path,
                            stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert f"127.0.0.1:{port}" in line, (line, proc.poll())
    return proc, port


def test_typed_actions_reach_the_plc_and_an_unknown_line_is_named(tmp_path):
    proc, port = _emulator(tmp_path, subprocess.PIPE)
    assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
    try:
        assert "`help` lists them" in proc.stdout.readline()
        proc.stdin.write("chian open\nhelp\nchain open\n")
        proc.stdin.flush()
        complaint = proc.stderr.readline()
        assert complaint.startswith("rig emulator: unknown operator action 'chian open'; known: chain open, chain close")
        listing = [proc.stdout.readline() for _ in range(1 + 8)]
        assert "operator actions" in listing[0] and any("endstop open" in line for line in listing)
        assert "e-stop chain OPEN" in proc.stdout.readline()
        with PlcClient().connect("127.0.0.1", port) as cli:
            st = wait_until(lambda: (s := cli.status()).chain_open and s, 10, what="the chain open in DB102")
            assert st.chain_open
            proc.stdin.write("chain close\n")
            proc.stdin.flush()
            wait_until(lambda: not cli.status().chain_open, 10, what="the chain closed in DB102")
            proc.stdin.close()  # the end of stdin: the person went away, the CPU runs on
            time.sleep(0.5)
            assert proc.poll() is None
            st = cli.status()
            assert st.state in (State.IDLE, State.FAULT) and st.fault in (Fault.NONE, Fault.ESTOP_CHAIN)
    finally:
        proc.terminate()
        proc.wait(10)
    assert "Traceback" not in proc.stderr.read()


def test_an_emulator_without_stdin_serves_on(tmp_path):
    proc, port = _emulator(tmp_path, subprocess.DEVNULL)  # at its end at once, as under nohup or a service manager
    try:
        time.sleep(0.5)
        assert proc.poll() is None
        with PlcClient().connect("127.0.0.1", port) as cli:
            assert cli.status().state == State.IDLE
    finally:
        proc.terminate()
        proc.wait(10)
    assert "Traceback" not in (proc.stderr.read() if proc.stderr else "")
