"""RigDriver over the S7 client: what a sweep run means in PLC commands.

Safety: ``safe_stop`` asks the PLC to STOP (outputs 0, state IDLE); if that
cannot be delivered it falls back to the client's e-stop path
(``outputs_zero``), which in turn stops the heartbeat so the PLC's watchdog
zeroes the outputs within 500 ms. Neither path raises.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from rig.plc.client import PlcClient
from rig.plc.errors import PlcConnectionError, PlcError, PlcStopMode, PlcTimeout
from rig.plc.interface import CpuMode, State
from rig.settings import PlcSettings
from rig.sweep.driver import VALVE_MASK

log = logging.getLogger(__name__)


class PlcDriver:
    def __init__(self, settings: PlcSettings, client: PlcClient | None = None):
        self.settings = settings
        self.client = client or PlcClient(estop_budget=settings.estop_budget_s)
        self._lock = threading.Lock()
        self.last_error: str | None = None

    @property
    def address(self) -> str:
        return f"{self.settings.host}:{self.settings.port} (rack {self.settings.rack}, slot {self.settings.slot})"

    def connect(self, timeout_s: float = 5.0) -> None:
        s = self.settings
        try:
            self.client.connect(s.host, s.port, s.rack, s.slot)
        except PlcError as err:
            self.last_error = str(err)
            raise

    def bind_lease(self, alive, on_poll) -> None:
        """The heartbeat beats only while ``alive()``; ``on_poll()`` is called from the client's waits."""
        self.client.beat_gate = alive
        self.client.on_poll = on_poll

    def prepare(self, counts: np.ndarray) -> None:
        self.client.upload_tables(counts)

    def run(self, valves: str, n_samples: int, timeout_s: float, cancelled: threading.Event) -> int:
        run_id = self.client.start_run(VALVE_MASK[valves], int(n_samples))
        # An abort from another thread STOPs the PLC, which ends wait_done with PlcRunAborted.
        self.client.wait_done(timeout_s, run_id)
        return run_id

    def safe_stop(self, reason: str) -> None:
        try:
            st = self.client.status()
            if st.state in (State.HOMING, State.RUNNING):
                self.client.stop()
            if not self.client.status().outputs_zero:
                raise PlcError("outputs not at 0 after STOP")
        except Exception as err:  # any doubt: the e-stop path, which never raises
            self.last_error = f"safe stop ({reason}): {err}"
            self.client.outputs_zero(f"{reason}; STOP failed: {err}")

    def estop(self) -> None:
        try:
            self.client.estop()
        except PlcError as err:
            # The client has stopped the heartbeat: the watchdog zeroes the outputs.
            self.last_error = str(err)
            raise

    def reset(self) -> None:
        self.client.reset()

    def recover(self, timeout_s: float) -> None:
        """After a failed point: wait (up to ``timeout_s``) for the link and for RUN, then reset.

        A failed point often means the link broke or the CPU went to STOP. The
        client reconnects in the background, and a CPU back in RUN restarts
        with OB100 (fault "CPU restart"); a plain ``reset()`` right after the
        failure would fail at once and end a sweep that could go on.
        """
        deadline = time.monotonic() + timeout_s
        try:
            self.client.wait_connected(timeout_s)
            while True:
                try:
                    if self.client.cpu_mode() == CpuMode.RUN:
                        self.client.reset()
                        break
                    why = "the PLC CPU is in STOP mode"
                except (PlcConnectionError, PlcTimeout) as err:
                    # the link broke again or one answer was late (the reset included): the client
                    # reconnects in the background, and the deadline is the only limit
                    why = str(err)
                    self.client.wait_connected(max(deadline - time.monotonic(), 0.0))
                if time.monotonic() > deadline:
                    raise PlcStopMode(f"the rig did not come back within {timeout_s:g} s: {why}")
                if self.client.on_poll is not None:
                    self.client.on_poll()  # the waiting sweep shows that it is alive (rig.sweep.lease)
                time.sleep(0.05)
        except PlcError as err:
            self.last_error = f"recover: {err}"
            raise

    def status(self) -> dict:
        out = {"address": self.address, "connected": self.client.connected, "pdu": self.client.pdu_length,
               "heartbeat_running": self.client.heartbeat_running, "heartbeat": self.client.heartbeats_sent,
               "reconnects": self.client.reconnects, "last_error": self.last_error,
               "program_problem": self.client.program_problem}  # not None: a foreign or other-version program
        if not self.client.connected:
            return out
        try:
            st = self.client.status()
            mode = self.client.cpu_mode()
        except PlcError as err:
            out["error"] = str(err)
            return out
        out.update({
            "cpu": "CPU 314 (S7-300)",
            "mode": "RUN" if mode == CpuMode.RUN else mode.name,
            "state": st.state.name.lower() if hasattr(st.state, "name") else str(st.state),
            "fault": st.fault.name.lower() if hasattr(st.fault, "name") else str(st.fault),
            "watchdog_tripped": st.watchdog_tripped,
            "estop_active": st.estop_active,
            "run_id": st.run_id,
            "sample_index": st.sample_index,
            "outputs": [st.out1, st.out2],
        })
        return out

    def identity(self) -> dict:
        return {"address": self.address, "pdu": self.client.pdu_length}

    def close(self) -> None:
        try:
            self.safe_stop("service shutting down")
        finally:
            self.client.close()
