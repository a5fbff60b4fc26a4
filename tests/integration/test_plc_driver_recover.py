"""PlcDriver.recover after a failed point: one late answer or a link drop during the reset itself must
not end a sweep whose recovery time has not run out (CI once lost a sweep to a 1 s receive timeout on
the e-stop release write under load), and a rig that never comes back still ends it, saying why."""

from __future__ import annotations

import pytest

from rig.plc.errors import PlcCommandRejected, PlcConnectionError, PlcStopMode, PlcTimeout
from rig.plc.interface import CpuMode
from rig.settings import PlcSettings
from rig.sweep.plc_driver import PlcDriver


class FakeClient:
    def __init__(self, reset_failures):
        self.reset_failures = list(reset_failures)  # what reset() raises, in order, before it succeeds
        self.resets = self.waits = 0
        self.on_poll = None  # the lease's hook (rig.sweep.lease), not bound here

    def wait_connected(self, timeout):
        self.waits += 1

    def cpu_mode(self):
        return CpuMode.RUN

    def recover_reset(self):
        self.resets += 1
        if self.reset_failures:
            raise self.reset_failures.pop(0)
        return ""


def driver(client):
    return PlcDriver(PlcSettings(), client=client)


def test_a_reset_that_meets_a_late_answer_or_a_broken_link_is_tried_again():
    cli = FakeClient([PlcConnectionError("e-stop release: link to the PLC failed: Receive timeout"),
                      PlcTimeout("reset: no answer from the PLC program within 2 s")])
    driver(cli).recover(5.0)
    assert cli.resets == 3 and cli.waits >= 3


def test_a_rig_that_never_answers_ends_the_recovery_at_its_deadline_with_the_reason():
    cli = FakeClient([PlcConnectionError("e-stop release: Receive timeout")] * 1000)
    d = driver(cli)
    with pytest.raises(PlcStopMode, match="did not come back within 0.3 s: e-stop release: Receive timeout"):
        d.recover(0.3)
    assert cli.resets >= 2 and d.last_error.startswith("recover: ")


def test_a_refused_reset_is_not_retried():
    cli = FakeClient([PlcCommandRejected("PLC rejected RESET: ESTOP_ACTIVE")])
    with pytest.raises(PlcCommandRejected):
        driver(cli).recover(5.0)
    assert cli.resets == 1


def test_the_e_stop_budget_is_a_checked_plc_setting_that_reaches_the_client():
    from pydantic import ValidationError

    assert PlcDriver(PlcSettings()).client.estop_budget == 0.040  # the rig's default
    assert PlcDriver(PlcSettings(estop_budget_s=0.25)).client.estop_budget == 0.25
    for bad in (0, -1, 5.0):
        with pytest.raises(ValidationError, match="estop_budget_s"):
            PlcSettings(estop_budget_s=bad)
