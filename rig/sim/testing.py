"""Helpers shared by the PLC tests (no fixtures file at tests/ level is ours to edit)."""

from __future__ import annotations

import contextlib
import time

from rig.plc.client import PlcClient
from rig.sim.emulator import EmulatedPlc


def wait_until(predicate, timeout: float = 5.0, interval: float = 0.002, what: str = "condition"):
    """Poll ``predicate`` until it returns a truthy value; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


@contextlib.contextmanager
def rig_session(tmp_path=None, client: bool = True, **emu_kwargs):
    """An emulator on a free port of 127.0.0.1 and (optionally) a connected client."""
    emu = EmulatedPlc(export_dir=tmp_path, **emu_kwargs).start()
    cli = None
    try:
        if client:
            cli = PlcClient().connect("127.0.0.1", emu.port)
            wait_until(lambda: cli.heartbeat_running, 2.0, what="first heartbeat")
        yield emu, cli
    finally:
        if cli is not None:
            cli.close()
        emu.stop()
