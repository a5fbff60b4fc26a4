"""An e-stop refused because both PLC links were held (a starved machine: the heartbeat's write
and a status read each held one) stops the heartbeat, so the watchdog zeroes the outputs. The
link stays up; the e-stop is then delivered as soon as a link is free, and the heartbeat beats
again: the PLC holds the e-stop until a person's reset, and after it a run may start. (Before,
the heartbeat stayed stopped for good: every start failed with "the heartbeat is not running".)"""

from __future__ import annotations

import pytest

from rig.model import command_table
from rig.plc.client import PlcClient
from rig.plc.errors import PlcConnectionError
from rig.sim.emulator import EmulatedPlc
from rig.sim.testing import wait_until


def test_an_e_stop_refused_for_busy_links_is_delivered_when_they_free_and_the_heartbeat_comes_back():
    with EmulatedPlc(time_scale=0.0) as emu:
        cli = PlcClient().connect("127.0.0.1", emu.port)
        try:
            wait_until(lambda: cli.heartbeat_running, 5.0, what="first heartbeat")
            cli.upload_tables(command_table(20, 5).counts)
            assert cli._safety.lock.acquire(timeout=5) and cli._main.lock.acquire(timeout=5)  # both links held
            try:
                with pytest.raises(PlcConnectionError, match="could not be delivered"):
                    cli.estop()
                assert not cli.heartbeat_running  # no beat: the watchdog's turn
                assert not emu.status().estop_active
            finally:
                cli._main.lock.release()
                cli._safety.lock.release()
            wait_until(lambda: emu.status().estop_active, 5.0, what="the pending e-stop on the PLC")
            wait_until(lambda: cli.heartbeat_running, 5.0, what="the heartbeat back")
            hold = cli.hold()
            assert hold is not None and hold.person, hold  # a person's e-stop: only a person's reset clears it
            cli.reset()
            wait_until(lambda: not emu.status().estop_active and cli.hold() is None, 10.0, what="the reset")
            run_id = cli.start_run(3, 2000)
            cli.wait_done(30.0, run_id)
        finally:
            cli.close()
