"""The service identifies the program before it writes anything (issue 19).

Against an S7 stack that is not this project's: python-snap7 2.x's native snap7 server, run in a
subprocess from ``.venv/snap7v2`` (``make .venv/.installed`` puts it there; 2.x and 3.x cannot
share one environment). It logs every write request, and its DB bytes are read back at the end.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.plc import interface as I
from rig.plc.client import PlcClient
from rig.plc.errors import PlcConnectionError, PlcProgramMismatch
from rig.settings import PlcSettings
from rig.sim.testing import rig_session, wait_until
from rig.sweep.plc_driver import PlcDriver

REPO = Path(__file__).resolve().parents[2]
SNAP7V2 = REPO / ".venv" / "snap7v2"
FOREIGN = Path(__file__).parents[1] / "foreign_s7.py"


def _env() -> dict[str, str]:
    if not (SNAP7V2 / "snap7" / "__init__.py").exists():
        raise AssertionError(f"python-snap7 2.x is not installed in {SNAP7V2}: run `make .venv/.installed`")
    return {**os.environ, "PYTHONPATH": str(SNAP7V2)}


def _free_port() -> int:
    from tests.stack import free_port  # a port no other xdist worker hands out

    return free_port()


class Foreign:
    def __init__(self, proc: subprocess.Popen, port: int):
        self.proc, self.port = proc, port

    def dump(self) -> dict:
        self.proc.stdin.write("dump\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        assert line, f"the foreign server died: {self.proc.stderr.read()}"
        return json.loads(line)


@contextlib.contextmanager
def foreign_server(layout: str):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, str(FOREIGN), "server", str(port), layout], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        yield Foreign(proc, port)
    finally:
        proc.stdin.close()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.mark.parametrize("layout,reason", [
    ("foreign", r"DB100 \(control DB\) is missing or shorter than the 32 bytes"),
    ("no-db101", r"DB101 \(waveform DB\) is missing or shorter than the 8000 bytes"),
    ("wrong-magic", r"DB102 carries no EHES rig program signature \(magic 0x12345678"),
    ("wrong-version", rf"program version 1; this service speaks version {I.PROGRAM_VERSION}"),
    # right sizes, right signature, a CPU 314's PDU: only the cycle counter that does not move gives it away
    ("mimic", r"cycle counter in DB102 \(byte 8\) stayed at 0 .* no program cycles in them"),
])
def test_nothing_is_written_to_a_plc_that_does_not_run_this_program(layout, reason):
    with foreign_server(layout) as srv:
        before = srv.dump()
        with pytest.raises(PlcProgramMismatch, match=reason) as exc:
            PlcClient().connect("127.0.0.1", srv.port)
        assert "nothing was written" in str(exc.value)
        driver = PlcDriver(PlcSettings(host="127.0.0.1", port=srv.port))
        with pytest.raises(PlcConnectionError):
            driver.connect()
        health = driver.status()
        assert health["connected"] is False and health["heartbeat_running"] is False
        assert health["program_problem"] and exc.value.reason == health["program_problem"]
        assert "nothing was written" in health["last_error"]
        after = srv.dump()
    assert after["writes"] == [], after["writes"]  # the server logged reads only
    assert after["events"] > before["events"]  # ... and it did log them: the check can see a request
    assert after["dbs"] == before["dbs"]


def test_a_foreign_server_is_not_reported_as_a_running_heartbeat_by_the_service_loop():
    """What `rig serve` does at start-up: connect fails, retry in the background, reading only."""
    from rig.api import cli as api_cli  # build_service() starts this loop when the first connect fails

    with foreign_server("foreign") as srv:
        driver = PlcDriver(PlcSettings(host="127.0.0.1", port=srv.port))
        with pytest.raises(PlcConnectionError):
            driver.connect()
        api_cli._retry_connect_in_background(driver)
        time.sleep(1.8)  # two retries (0.5 s, then 1 s)
        health = driver.status()
        dump = srv.dump()
        driver.settings = PlcSettings(host="127.0.0.1", port=_free_port())  # the daemon loop retries a closed port
    assert health["connected"] is False and health["heartbeat_running"] is False
    assert "DB100" in health["program_problem"] and "DB100" in health["last_error"]
    assert dump["writes"] == [] and dump["events"] >= 3 * 4  # several read-only attempts, no write


def test_a_cpu_in_stop_is_not_written_to_until_it_runs_and_its_counter_moves():
    """In STOP no cycle proves whose DBs these are: refuse at once, re-identify reading only, start on RUN."""
    with rig_session(client=False, time_scale=0.0) as (emu, _):
        emu.set_cpu_mode("STOP")
        writes = len(emu.control_writes())
        with pytest.raises(PlcProgramMismatch, match="CPU is in STOP") as exc:
            PlcClient().connect("127.0.0.1", emu.port)
        assert "nothing was written" in str(exc.value)
        driver = PlcDriver(PlcSettings(host="127.0.0.1", port=emu.port))
        with pytest.raises(PlcConnectionError):
            driver.connect()
        assert "STOP" in driver.status()["program_problem"]
        assert len(emu.control_writes()) == writes  # not even a heartbeat
        emu.set_cpu_mode("RUN")
        cli = PlcClient().connect("127.0.0.1", emu.port)
        try:
            assert cli.program_problem is None
            wait_until(lambda: len(emu.control_writes()) > writes, 2.0, what="heartbeats once the program cycles")
        finally:
            cli.close()


def test_a_program_swapped_under_a_live_client_stops_the_writes_and_is_recovered_reading_only():
    with rig_session(time_scale=0.0) as (emu, cli):
        assert cli.program_problem is None and cli.heartbeat_running
        other = I.PROGRAM_VERSION + 1
        emu.signature_override = (other, I.PROGRAM_MAGIC)  # someone loaded another version of the program
        wait_until(lambda: not cli.connected, 2.0, what="the client noticed the other program")
        assert f"version {other}" in cli.program_problem and f"version {other}" in cli.down_reason
        writes = len(emu.control_writes())
        with pytest.raises(PlcProgramMismatch, match="nothing written"):
            cli.estop()
        with pytest.raises(PlcProgramMismatch):
            cli.upload_tables([0, 1, 0, -1])
        time.sleep(0.5)  # heartbeats would have come every 100 ms
        assert len(emu.control_writes()) == writes  # not one write since
        assert not cli.heartbeat_running
        emu.signature_override = None  # the rig's own program is back
        cli.wait_connected(5.0)
        assert cli.program_problem is None
        wait_until(lambda: len(emu.control_writes()) > writes, 2.0, what="heartbeats again")
        cli.upload_tables([0, 1, 0, -1])
        rid = cli.start_run("single", 10)
        assert cli.wait_done(5.0).run_id == rid


def test_an_independent_s7_client_reads_the_emulators_dbs():
    """python-snap7 2.x's native client (C snap7), not the 3.x stack the emulator is built on."""
    with rig_session(time_scale=0.0) as (emu, cli):
        cli.upload_tables([0, 1000, 0, -1000])
        out = subprocess.run([sys.executable, str(FOREIGN), "client", str(emu.port)], capture_output=True,
                             text=True, env=_env(), timeout=30)
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout)
        ctrl = bytes(emu._ctrl)
    assert got["pdu"] == I.CPU_PDU_BYTES
    st = I.decode_status(bytes.fromhex(got["db102"]))
    assert st.magic == I.PROGRAM_MAGIC and st.program_version == I.PROGRAM_VERSION
    assert st.checksum_length == 4 and st.checksum1 == I.table_checksum([0, 1000, 0, -1000])
    db100 = bytes.fromhex(got["db100"])
    assert db100[I.CTL_TABLE_LENGTH:I.CTL_TABLE_LENGTH + 2] == ctrl[I.CTL_TABLE_LENGTH:I.CTL_TABLE_LENGTH + 2] == b"\x00\x04"
    assert bytes.fromhex(got["db101_head"])[:8] == bytes.fromhex("000003e80000fc18")


def test_the_foreign_server_script_carries_this_program_version():
    """tests/foreign_s7.py runs without rig (python-snap7 2.x): its 'right' signature must be ours."""
    import re

    text = (Path(__file__).parents[1] / "foreign_s7.py").read_text()
    assert int(re.search(r"^PROGRAM_VERSION = (\d+)", text, re.M).group(1)) == I.PROGRAM_VERSION
