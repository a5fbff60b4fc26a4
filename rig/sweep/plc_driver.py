"""RigDriver over the S7 client: what a sweep run means in PLC commands.

Safety: ``safe_stop`` asks the PLC to STOP (outputs 0, state IDLE); if that
cannot be delivered it falls back to the client's e-stop path
(``outputs_zero``), which in turn stops the heartbeat so the PLC's watchdog
zeroes the outputs within 500 ms. Neither path raises.

``check_ready`` refuses (PlcNotReady, 409) while the PLC is not connected and identified, its
CPU is in STOP, or it reports an e-stop or a fault; the runner asks before a sweep starts, before
a resume and before every point. ``recover`` clears only what the host may clear itself
(rig.plc.holds); an e-stop or a fault a person must look at waits for a person's ``reset``.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from rig.plc.client import PlcClient
from rig.plc.errors import PlcConnectionError, PlcError, PlcNotReady, PlcResetRequired, PlcStopMode, PlcTimeout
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
        self.last_recovery: str | None = None  # what the last recovery cleared (rig.plc.holds)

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
        """A person's reset (POST /api/reset, the dashboard's Reset): clears an e-stop and any fault,
        and the last error with them (health shows it until the condition is gone)."""
        self.client.reset()
        self.last_error = None

    def check_ready(self) -> None:
        """Raise PlcNotReady (PlcResetRequired for what only a person's reset clears), naming why,
        unless a run may start now: the PLC connected and identified, its CPU in RUN, no e-stop
        requested, no fault latched."""
        c = self.client
        if not c.connected:
            why = (f"it does not run the rig's program: {c.program_problem}" if c.program_problem
                   else c.down_reason)
            raise PlcNotReady(f"the PLC at {self.address} is not connected and identified ({why}); "
                              "nothing starts until it is")
        try:
            hold = c.hold()
            mode = c.cpu_mode()
        except PlcError as err:
            raise PlcNotReady(f"the PLC at {self.address} could not be checked before starting: {err}") from err
        if hold is not None:
            if hold.person:
                raise PlcResetRequired(hold.reason)
            raise PlcNotReady(f"{hold.reason}; press Reset (POST /api/reset) first")
        if mode != CpuMode.RUN:
            raise PlcNotReady("the PLC CPU is in STOP mode; put it in RUN first")

    def recover(self, timeout_s: float) -> str:
        """After a failed point: wait (up to ``timeout_s``) for the link and for RUN, then clear
        what the host may clear itself (``PlcClient.recover_reset``) and return what it cleared.

        A failed point often means the link broke or the CPU went to STOP. The client reconnects
        in the background; a plain reset right after the failure would fail at once and end a
        sweep that could go on. An e-stop or a fault a person must look at (watchdog, end stop,
        sensor, overrun, CPU restart, homing timeout, ...) raises PlcResetRequired at once.
        """
        deadline = time.monotonic() + timeout_s
        cleared = ""
        try:
            self.client.wait_connected(timeout_s)
            while True:
                try:
                    if self.client.cpu_mode() == CpuMode.RUN:
                        cleared = self.client.recover_reset()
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
        self.last_recovery = cleared or None
        if cleared:
            log.warning("recovery after a failed point cleared %s", cleared)
        return cleared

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
            "estop_chain_open": st.chain_open,  # the hardwired chain (I0.2): a fault no command clears while open
            "valve_enable": st.enable,  # Q4.2: the valves (and pump) enabled, only while homing or running
            "run_id": st.run_id,
            "sample_index": st.sample_index,
            "outputs": [st.out1, st.out2],
        })
        try:  # why nothing may start, and whether only a person's reset clears it (the dashboard's banner)
            hold = self.client.hold(st)
        except PlcError as err:
            out["error"] = str(err)
            return out
        out["blocked"] = None if hold is None else hold.reason
        out["person_reset_required"] = hold is not None and hold.person
        return out

    def identity(self) -> dict:
        return {"address": self.address, "pdu": self.client.pdu_length}

    def close(self) -> None:
        try:
            self.safe_stop("service shutting down")
        finally:
            self.client.close()
