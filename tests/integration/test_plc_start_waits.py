"""start_run waits, in real time, for a heartbeat that is only late (the scripted client of
tests/unit/test_plc_start_checks.py; it polls with real sleeps, so it is not a unit test)."""

from __future__ import annotations

from rig.plc import client as client_mod
from rig.plc.interface import Command
from tests.unit.test_plc_start_checks import scripted


def test_a_heartbeat_that_is_only_late_is_waited_for_and_the_run_starts():
    cli = scripted(beating=False)
    polls = []

    def beat_arrives():  # the supervisor's next beat lands while start_run waits
        polls.append(1)
        cli._hb_last_ok = client_mod.time.monotonic()

    cli.on_poll = beat_arrives
    assert not cli.heartbeat_running
    assert cli.start_run(1, 100) == 5
    assert polls and cli.commands == [Command.START]
