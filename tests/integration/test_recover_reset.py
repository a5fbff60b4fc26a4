"""PlcClient.recover_reset against the emulator: it clears this host's own e-stop and names it,
writes nothing when a person's e-stop is latched, and puts back a person's e-stop that arrives
while it releases its own (issue 24)."""

from __future__ import annotations

import pytest

from rig.plc import interface as I
from rig.plc.client import PlcClient
from rig.plc.errors import PlcResetRequired
from rig.plc.interface import Fault, State
from rig.sim.emulator import EmulatedPlc
from rig.sim.testing import wait_until

pytestmark = pytest.mark.timeout(120)


@pytest.fixture()
def rig():
    with EmulatedPlc(time_scale=0.0) as emu:
        cli = PlcClient().connect("127.0.0.1", emu.port)
        try:
            wait_until(lambda: cli.heartbeat_running, 5.0, what="first heartbeat")
            yield emu, cli
        finally:
            cli.close()


def _estopped(emu):
    wait_until(lambda: emu.status().estop_active and emu.status().state == State.FAULT, 5.0, what="the e-stop seen")


def test_the_host_s_own_e_stop_is_cleared_and_named(rig):
    emu, cli = rig
    assert cli.outputs_zero("run 3: no answer within 2 s")
    _estopped(emu)
    assert cli.recover_reset() == "this host's own e-stop (run 3: no answer within 2 s)"
    assert emu.status().state == State.IDLE and not emu.status().estop_active


def test_a_person_s_e_stop_is_refused_and_nothing_is_written(rig):
    emu, cli = rig
    cli.estop()  # a person's (the API, the dashboard)
    _estopped(emu)
    def commands():  # every write to DB100 but the heartbeat's
        return [w for w in emu.control_writes() if w.start != I.CTL_HEARTBEAT]

    writes = len(commands())
    with pytest.raises(PlcResetRequired, match="e-stopped; only a person's reset clears it"):
        cli.recover_reset()
    assert len(commands()) == writes  # not the e-stop release, not RESET
    assert emu.status().estop_active and emu.status().fault == Fault.ESTOP
    cli.reset()  # the person's reset clears it
    assert emu.status().state == State.IDLE


def test_a_person_s_e_stop_that_crosses_the_release_is_put_back(rig):
    emu, cli = rig
    assert cli.outputs_zero("the host's own timeout")
    _estopped(emu)
    release = cli._release_estop

    def release_then_a_person_presses():
        done = release()
        cli.estop()  # lands right after the release write
        return done

    cli._release_estop = release_then_a_person_presses
    with pytest.raises(PlcResetRequired, match="a person's e-stop arrived during it"):
        cli.recover_reset()
    _estopped(emu)
    assert emu.status().fault == Fault.ESTOP
    with pytest.raises(PlcResetRequired):  # and it stays the person's
        cli.recover_reset()
