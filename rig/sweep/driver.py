"""What the sweep runner needs from the rig, whatever talks to it.

``PlcDriver`` (rig.sweep.plc_driver) implements it over the S7 client; the
protocol keeps the orchestration free of data-block details.
"""

from __future__ import annotations

import threading
from typing import Protocol

import numpy as np

VALVE_MASK = {"single": 0b01, "dual": 0b11}


class RigDriver(Protocol):
    def prepare(self, counts: np.ndarray) -> None:
        """Upload the identical table to both valves and verify it by read-back; raise otherwise."""

    def run(self, valves: str, n_samples: int, timeout_s: float, cancelled: threading.Event) -> int:
        """Home, play ``n_samples`` with the valves of ``valves`` enabled, wait for done; return the run id."""

    def safe_stop(self, reason: str) -> None:
        """Outputs to 0 V now (stop the run); must not raise."""

    def estop(self) -> None:
        """E-stop: outputs to 0 V at once, latched until reset; must return fast."""

    def reset(self) -> None:
        """A person's reset: clear a fault or e-stop so the next run may start."""

    def check_ready(self) -> None:
        """Raise (a RigError naming why) unless a run may start now: the rig connected and identified,
        no e-stop, no fault. Asked before a sweep starts, before a resume and before every point."""

    def recover(self, timeout_s: float) -> str:
        """After a failed point: wait up to ``timeout_s`` for the rig to be reachable and running, then
        clear only what the host may clear itself; return what it cleared. An e-stop or a fault that
        a person must look at raises instead (only ``reset``, a person's, clears it)."""

    def status(self) -> dict:
        """Connection, CPU mode, state, heartbeat: for health and the dashboard."""

    def identity(self) -> dict:
        """CPU identity (order code, module, serial) for the sweep's record."""
