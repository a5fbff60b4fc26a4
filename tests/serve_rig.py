"""``rig serve`` as a subprocess against the emulated rig (the harness of the adversarial passes).

The emulated PLC runs in the test process (``emu.status()`` is the PLC's own word); ``rig serve``
gets a config file of its own with a free e-stop port and any extra ``[service]`` settings.
Every wait is for a condition with a generous bound."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from rig.sim.testing import HARNESS_ESTOP_BUDGET_S, wait_until
from tests.stack import TOKEN, free_port

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def get(url: str, **kw):
    try:
        return httpx.get(url, timeout=3, **kw)
    except httpx.HTTPError:
        return None


@dataclass
class Served:
    proc: subprocess.Popen
    url: str
    port: int
    estop_port: int
    emu: object
    log: Path

    @property
    def estop_url(self) -> str:
        return f"http://127.0.0.1:{self.estop_port}/estop"

    def health(self) -> dict:
        r = httpx.get(f"{self.url}/api/health", timeout=10)
        r.raise_for_status()
        return r.json()


def write_config(tmp: Path, estop_port: int, service: dict | None = None) -> Path:
    text = (Path(__file__).resolve().parents[1] / "config" / "rig.toml").read_text()
    assert "estop_port = 8001" in text
    text = text.replace("estop_port = 8001", f"estop_port = {estop_port}")
    # as the tests' stack: the service is under test, not this host's scheduler; the emulated PLC
    # in the test process can take longer than a CPU 314's few ms to acknowledge an e-stop
    text, n = re.subn(r"(?m)^estop_budget_s = \S+", f"estop_budget_s = {HARNESS_ESTOP_BUDGET_S}", text)
    assert n == 1
    for key, value in (service or {}).items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        assert n == 1, key
    cfg = tmp / "rig.toml"
    cfg.write_text(text)
    return cfg


@contextmanager
def rig_serve(tmp: Path, workers: int = 1, service: dict | None = None, estop_port: int | None = None,
              emulator=None, wait_up: bool = True):
    from rig.sim.emulator import EmulatedPlc

    tmp.mkdir(parents=True, exist_ok=True)
    emu = emulator or EmulatedPlc(export_dir=tmp / "exports", time_scale=1.0).start()
    port, estop_port = free_port(), estop_port or free_port()
    cfg = write_config(tmp, estop_port, service)
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--config", str(cfg), "--workers", str(workers),
           "--port", str(port), "--db", str(tmp / "rig.db"), "--export-dir", str(tmp / "exports"),
           "--plc", f"127.0.0.1:{emu.port}"]
    log_path = tmp / "serve.log"
    log = open(log_path, "wb")
    proc = subprocess.Popen(cmd, env={**os.environ, "RIG_API_TOKEN": TOKEN}, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        if wait_up:
            wait_until(lambda: proc.poll() is not None or get(f"{url}/api/health") is not None, 300, 0.2, "rig serve up")
            assert proc.poll() is None, log_path.read_text()
        yield Served(proc, url, port, estop_port, emu, log_path)
    finally:
        stop_served(proc, log, emu if emulator is None else None)


def stop_served(proc: subprocess.Popen, log, emu=None) -> None:
    """End a `rig serve` started by a test: SIGTERM (its own clean shutdown), SIGKILL after 30 s;
    then close its log and stop the emulated PLC it drove (when the test owns it)."""
    try:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
    finally:
        log.close()
        if emu is not None:
            emu.stop()


def wait_ready(s: Served, timeout: float = 180) -> dict:
    """Until the PLC is connected and the e-stop listener listens (health's word)."""
    def ready():
        r = get(f"{s.url}/api/health")
        if r is None or r.status_code != 200:
            return None
        h = r.json()
        lst = h.get("estop_listener") or {}
        return h if h["plc"].get("connected") and lst.get("port") and not lst.get("error") else None
    return wait_until(ready, timeout, 0.2, "the PLC connected and the e-stop listener up")


def raw_request(port: int, data: bytes, timeout: float = 5.0) -> bytes:
    """Send bytes on a fresh connection; what came back until the server closed (or the timeout)."""
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as sock:
        sock.sendall(data)
        out = b""
        try:
            while chunk := sock.recv(65536):
                out += chunk
        except (TimeoutError, ConnectionResetError):
            pass
        return out
