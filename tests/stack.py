"""A whole rig stack for tests: emulated PLC + rig + VIBXPERT, the service on real SQLite,
uvicorn on a free loopback port, and an HTTP client. Everything over real TCP."""

from __future__ import annotations

import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import uvicorn

from rig.api.app import create_app
from rig.api.auth import TokenGuard
from rig.api.cli import build_service
from rig.model.params import load_params
from rig.settings import Settings, PlcSettings, ServiceSettings, SweepSettings
from rig.sweep.plc_driver import PlcDriver
from tests.sim_plc.emulator import EmulatedPlc

TOKEN = "test-token-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    def __init__(self, tmp: Path, effects=None, time_scale=0.0, sweep_settings=None, seed=0):
        self.tmp = tmp
        self.exports = tmp / "exports"
        self.emulator = EmulatedPlc(export_dir=self.exports, effects=effects or {}, time_scale=time_scale, seed=seed).start()
        self.settings = Settings(
            plc=PlcSettings(host="127.0.0.1", port=self.emulator.port),
            service=ServiceSettings(database=str(tmp / "rig.db"), export_dir=str(self.exports),
                                    export_root=str(tmp / "sweeps"), api_token=TOKEN, port=free_port()),
            sweep=sweep_settings or SweepSettings(export_timeout_s=20.0),
        )
        self.service = build_service(self.settings, load_params(), PlcDriver(self.settings.plc))
        self.app = create_app(self.service, TokenGuard(TOKEN))
        self.url = f"http://127.0.0.1:{self.settings.service.port}"
        self.server = uvicorn.Server(uvicorn.Config(self.app, host="127.0.0.1", port=self.settings.service.port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline:
                raise RuntimeError("the test server did not start")
            time.sleep(0.02)
        self.http = httpx.Client(base_url=self.url, timeout=30)
        self.auth = {"Authorization": f"Bearer {TOKEN}"}

    def post(self, path, json=None, auth=True):
        return self.http.post(path, json=json, headers=self.auth if auth else {})

    def sweep(self, sid):
        r = self.http.get(f"/api/sweeps/{sid}")
        r.raise_for_status()
        return r.json()

    def wait_state(self, sid, states, timeout=120.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.sweep(sid)
            if s["state"] in states:
                return s
            time.sleep(0.05)
        raise AssertionError(f"sweep {sid} did not reach {states} in {timeout} s; it is {s['state']}: {s['reason']}")

    def wait_points_done(self, sid, n, timeout=120.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.sweep(sid)
            if sum(p["state"] == "done" for p in s["points"]) >= n:
                return s
            time.sleep(0.05)
        raise AssertionError(f"sweep {sid}: fewer than {n} points done in {timeout} s")

    def close(self):
        self.http.close()
        self.server.should_exit = True
        self.thread.join(10)
        self.service.close()
        self.emulator.stop()


@contextmanager
def rig_stack(tmp: Path, **kw):
    st = Stack(tmp, **kw)
    try:
        yield st
    finally:
        st.close()
