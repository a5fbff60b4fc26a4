"""A reconnect delivers a pending e-stop before any command sees the link up.

Found under load: a sweep's point failed on a cut link, its e-stop could not be delivered (the
client then stops its heartbeat and marks the e-stop pending), and the recovery's reset() ran as soon
as the link was back, before the supervisor had sent the pending e-stop. That e-stop then landed on
the freshly reset PLC, and the next point was refused ("the PLC is in fault (emergency stop)").
The test widens that window on purpose: the pending e-stop takes 300 ms to go out."""

from __future__ import annotations

import threading
import time

from rig.model import command_table
from rig.plc.client import PlcClient
from rig.plc.interface import State
from rig.sim.emulator import EmulatedPlc
from rig.sim.testing import wait_until
from tests.stack import LinkProxy


def test_a_reset_waiting_for_the_link_comes_after_the_pending_e_stop():
    with EmulatedPlc(time_scale=0.0) as emu:
        proxy = LinkProxy(emu.port)
        cli = PlcClient().connect("127.0.0.1", proxy.port)
        try:
            wait_until(lambda: cli.heartbeat_running, 5.0, what="first heartbeat")
            cli.upload_tables(command_table(20, 5).counts)
            proxy.cut()
            wait_until(lambda: not cli.connected, 5.0, what="the client to see the cut")
            assert cli.outputs_zero("test: the link is cut") is False  # not delivered: now pending
            slow_estop = cli.estop

            def late_estop(**kw):
                time.sleep(0.3)  # the window, widened: the supervisor is slow to send the pending e-stop
                slow_estop(**kw)

            cli.estop = late_estop
            order = []

            def recovering_host():
                cli.wait_connected(30.0)
                order.append("link up seen")
                cli.reset()
                order.append("reset done")

            t = threading.Thread(target=recovering_host)
            t.start()
            proxy.restore()
            t.join(30.0)
            assert order == ["link up seen", "reset done"]
            st = cli.status()
            # the e-stop went out first and the reset cleared it: the PLC takes the next run
            assert not st.estop_active and st.state in (State.IDLE, State.DONE), (st.state, st.fault)
            wait_until(lambda: cli.heartbeat_running, 5.0, what="the heartbeat back after the reset")
            rid = cli.start_run("single", 100)
            assert cli.wait_done(10.0, rid).state == State.DONE
        finally:
            cli.close()
            proxy.close()
