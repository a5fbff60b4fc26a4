"""A port already in use is refused before anything starts, naming the option (issue 24).

``rig emulator`` beside another emulator on the same port: python-snap7's server sets
SO_REUSEPORT, so before this both listened and ``rig commission`` saw faults that were not there.
``rig demo`` with its API or e-stop port taken: uvicorn's "address already in use" came after the
emulator and the rig process had started, among INFO lines, with exit 3.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from rig.ports import check_ports_free, port_in_use
from rig.errors import ConfigError
from rig.sim.emulator import EmulatedPlc


def _rig(*argv, timeout=120, env=None):
    return subprocess.run([sys.executable, "-m", "rig.cli", *argv], capture_output=True, text=True, timeout=timeout,
                          env=env)


@pytest.fixture
def listener():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


def test_a_second_emulator_on_a_port_taken_by_the_first_is_refused(tmp_path):
    with EmulatedPlc(port=0, export_dir=tmp_path, time_scale=0.0) as emu:
        assert port_in_use("127.0.0.1", emu.port)  # the first listens with SO_REUSEPORT
        try:
            proc = _rig("emulator", "--port", str(emu.port), timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("a second emulator started on a port in use")
    assert proc.returncode == 2, proc.stderr
    assert f"--port {emu.port}" in proc.stderr and "already in use" in proc.stderr
    assert "Traceback" not in proc.stderr and "CPU 314 on" not in proc.stdout


@pytest.mark.parametrize("option", ["--port", "--estop-port"])
def test_demo_with_a_port_taken_exits_2_before_starting_anything(listener, option, tmp_path):
    free = {"--port": 0, "--estop-port": 0}
    for name in free:  # the other port: a free one
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            free[name] = s.getsockname()[1]
    free[option] = listener
    data = tmp_path / "demo"
    proc = _rig("demo", "--fast", "--data", str(data), "--port", str(free["--port"]),
                "--estop-port", str(free["--estop-port"]))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rig demo: error: "), proc.stderr
    assert f"{option} {listener}" in lines[0] and "already in use" in lines[0]
    assert "EHES rig demo" not in proc.stdout
    assert not (data / "exports").exists()  # nothing was started: not even the folders were made


def test_the_check_tells_a_free_port_from_a_taken_one(listener):
    check_ports_free("127.0.0.1", [(0, "--plc-port")])
    with socket.socket() as s:  # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert not port_in_use("127.0.0.1", port)
    with pytest.raises(ConfigError, match="--x"):
        check_ports_free("127.0.0.1", [(port, "--ok"), (listener, "--x")])


def test_serve_with_its_estop_port_taken_names_the_option_and_exits_2(listener, tmp_path):
    """`rig serve --estop-port` (two services on one host; the tests' own parallel services):
    a taken port is one line naming the option it came from."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = _rig("serve", "--port", str(port), "--estop-port", str(listener), "--db", str(tmp_path / "rig.db"),
                "--export-dir", str(tmp_path / "exports"), "--plc", "127.0.0.1:1",
                env={**os.environ, "RIG_API_TOKEN": "a-token-for-this-test-only"})
    assert proc.returncode == 2, proc.stderr
    assert f"--estop-port {listener}" in proc.stderr and "already in use" in proc.stderr
    assert "Traceback" not in proc.stderr
