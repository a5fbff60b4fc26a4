"""`rig serve` stops on SIGTERM with a dashboard's event stream open (rig.api.server.RigServer).

A ``GET /api/events`` stream never ends by itself, and uvicorn's graceful stop waited for it:
with a dashboard open the API process did not stop until the browser went away (systemd would
SIGKILL it after its own timeout, without ``service.close()``). Now its stop ends the streams
first; the stream's reader sees the end, and the process exits 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import httpx

from rig.sim.testing import wait_until
from tests.stack import TOKEN, free_port


def test_sigterm_with_an_open_event_stream_stops_rig_serve(tmp_path):
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=0.0).start()
    port = free_port()
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--port", str(port), "--estop-port", str(free_port()),
           "--db", str(tmp_path / "rig.db"), "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"]
    proc = subprocess.Popen(cmd, env={**os.environ, "RIG_API_TOKEN": TOKEN},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}"
    got: list[str] = []
    ended = threading.Event()

    def read():
        try:
            with httpx.stream("GET", f"{url}/api/events", timeout=httpx.Timeout(5, read=120)) as r:
                for chunk in r.iter_text():
                    got.append(chunk)
        except httpx.HTTPError as err:
            got.append(f"error: {type(err).__name__}")
        finally:
            ended.set()

    try:
        def up():
            try:
                return httpx.get(f"{url}/api/health", timeout=5).json()["rig_process"]["answered"]
            except (httpx.HTTPError, ValueError, KeyError):
                return False

        wait_until(up, 60, 0.2, "rig serve up")
        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        wait_until(lambda: any(": connected" in c for c in got), 20, 0.05, "the event stream open")
        assert httpx.get(f"{url}/api/health", timeout=5).json()["event_listeners"] == 1
        proc.terminate()
        try:
            code = proc.wait(20)  # it hung here until the stream's client went away
        except subprocess.TimeoutExpired:
            raise AssertionError("rig serve did not stop within 20 s with an event stream open") from None
        assert code == 0, proc.stderr.read()[-3000:] if proc.stderr else code
        assert ended.wait(10), "the stream's reader never saw the end"
        assert not any("dropped" in c for c in got), got  # closed for the stop, not dropped as a slow reader
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        emu.stop()
