"""A whole rig stack for tests: emulated PLC + rig + VIBXPERT, the service on real SQLite,
uvicorn on a free loopback port, and an HTTP client. Everything over real TCP.

The service has the layout of ``rig serve``: a rig core (PLC client, heartbeat, runner, the
writable store; ``st.rig``) behind its two unix sockets, and the API side (``st.service``: a
read-only store, the event log's tail, the channel's client). By default the rig core runs in
this process, so a test can reach into it (``st.rig.store``, ``st.rig.runner``);
``rig_process=True`` starts it as its own process, as ``rig serve`` does (``st.rig`` is None)."""

from __future__ import annotations

import itertools
import os
import shutil
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import uvicorn

from rig.api.app import create_app
from rig.api.server import RigServer
from rig.auth.token_guard import TokenGuard
from rig.api.cli import build_service, close_service
from rig.model.params import load_params
from rig.settings import Settings, PlcSettings, ServiceSettings, SweepSettings
from rig.api.channel import RigChannel, socket_dir
from rig.sweep.plc_driver import PlcDriver
from rig.sweep.rig_process import RigEndpoints, build_rig
from rig.api.service import RigService
from rig.sim.emulator import EmulatedPlc

TOKEN = "test-token-0123456789"


_PORT_BLOCK = 400
_ports = itertools.count()


def free_port() -> int:
    """A loopback port that is free now, for a server the test starts a moment later.

    Under pytest-xdist (``make test``) each worker takes its ports from a block of its own, below
    the kernel's ephemeral range (where every bind to port 0 lands, an emulated PLC's among them),
    so no other worker or server can take the port between this call and the server's bind.
    Alone, the kernel picks it (port 0)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw"):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]
    base = 20000 + int(worker[2:]) * _PORT_BLOCK
    for _ in range(_PORT_BLOCK):
        port = base + next(_ports) % _PORT_BLOCK
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds it
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port in {base}..{base + _PORT_BLOCK - 1} for xdist worker {worker}")


class LinkProxy:
    """A loopback TCP relay to the PLC whose link a test can cut and restore, while the PLC runs on."""

    def __init__(self, upstream_port: int):
        self.upstream = ("127.0.0.1", upstream_port)
        self._srv = socket.create_server(("127.0.0.1", 0))
        self._srv.settimeout(0.05)
        self.port = self._srv.getsockname()[1]
        self._lock = threading.Lock()
        self._socks: set[socket.socket] = set()
        self._cut = threading.Event()
        self._closed = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while not self._closed.is_set():
            try:
                conn, _ = self._srv.accept()
            except (socket.timeout, OSError):
                continue
            if self._cut.is_set():
                conn.close()  # cable pulled: connect attempts fail
                continue
            try:
                up = socket.create_connection(self.upstream, timeout=2)
            except OSError:
                conn.close()
                continue
            # The 2 s were for connecting only: a link idle for longer (the host waiting for an
            # export on a busy machine) must stay up, as a cable does.
            up.settimeout(None)
            conn.settimeout(None)
            with self._lock:
                self._socks |= {conn, up}
            for a, b in ((conn, up), (up, conn)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src, dst):
        try:
            while True:
                data = src.recv(65536)
                if not data or self._cut.is_set():
                    break
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                self._kill(s)

    def _kill(self, s):
        try:
            s.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        s.close()
        with self._lock:
            self._socks.discard(s)

    def cut(self):
        self._cut.set()
        with self._lock:
            socks = list(self._socks)
        for s in socks:
            self._kill(s)

    def restore(self):
        self._cut.clear()

    def close(self):
        self._closed.set()
        self.cut()
        self._srv.close()


class Stack:
    def __init__(self, tmp: Path, effects=None, time_scale=0.0, sweep_settings=None, seed=0, service_settings=None,
                 token_lifetime_s=None, link_proxy=False, emulator=None, token_clock=None, rig_process=False):
        self.tmp = tmp
        self.exports = tmp / "exports"
        # emulator: an already running PLC (anything with .port and .stop()) writing into tmp/exports
        self.emulator = emulator if emulator is not None else EmulatedPlc(
            export_dir=self.exports, effects=effects or {}, time_scale=time_scale, seed=seed).start()
        # link_proxy: the service reaches the PLC through a TCP relay that a test can cut (cable pulled)
        self.proxy = LinkProxy(self.emulator.port) if link_proxy else None
        self.settings = Settings(
            # The service's behaviour is under test here, not this host's scheduler: on a busy machine the
            # emulator in this process can take longer than a CPU 314's few ms to acknowledge an e-stop.
            plc=PlcSettings(host="127.0.0.1", port=self.proxy.port if self.proxy else self.emulator.port,
                            estop_budget_s=0.5),
            service=ServiceSettings(**{"database": str(tmp / "rig.db"), "export_dir": str(self.exports),
                                       "export_root": str(tmp / "sweeps"), "api_token": TOKEN, "port": free_port(),
                                       "estop_port": 0,  # the e-stop listener on a free port
                                       **(service_settings or {})}),
            # the emulator's e-stop chain is software: an unattended sweep needs no commissioning record
            sweep=(sweep_settings or SweepSettings(export_timeout_s=20.0)).model_copy(update={"emulated_chain": True}),
        )
        params = load_params()
        self.rig = self.endpoints = None
        if rig_process:
            self.service = build_service(self.settings, params)
        else:
            self.channel_dir = socket_dir()
            self.rig = build_rig(self.settings, params, PlcDriver(self.settings.plc))
            self.endpoints = RigEndpoints(self.rig, self.channel_dir)
            self.service = RigService(self.settings, params, RigChannel(self.channel_dir))
        self.guard = TokenGuard(TOKEN, token_lifetime_s, **({"clock": token_clock} if token_clock else {}))
        self.app = create_app(self.service, self.guard)
        self.url = f"http://127.0.0.1:{self.settings.service.port}"
        # the service's own server class: its stop ends the open event streams (a page left open
        # held each test's stop for the 10 s join below)
        self.server = RigServer(uvicorn.Config(self.app, host="127.0.0.1", port=self.settings.service.port,
                                               log_level="warning"), bus=self.service.bus)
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
        """A POST with the token. A sweep started here runs unattended unless the body says
        ``"unattended": false`` (then the test keeps the operator's presence itself, tests.presence):
        the tests that are not about the presence would otherwise each need a presence keeper."""
        if path == "/api/sweeps" and isinstance(json, dict) and "unattended" not in json:
            json = {**json, "unattended": True}
        return self.http.post(path, json=json, headers=self.auth if auth else {})

    @property
    def listener_url(self) -> str:
        """The rig process's e-stop listener (POST /estop, POST /presence)."""
        port = self.http.get("/api/health").json()["estop_listener"]["port"]
        return f"http://127.0.0.1:{port}"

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
        close_service(self.service)
        if self.rig is not None:
            self.endpoints.close()
            self.rig.close()
            self.rig.driver.close()
            shutil.rmtree(self.channel_dir, ignore_errors=True)
        self.emulator.stop()
        if self.proxy is not None:
            self.proxy.close()


@contextmanager
def rig_stack(tmp: Path, **kw):
    st = Stack(tmp, **kw)
    try:
        yield st
    finally:
        st.close()
