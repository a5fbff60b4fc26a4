"""The channel between the API process and the rig process (rig.protocol.channel, rig.api.channel, rig.sweep.channel, rig.protocol.wire):
typed calls, the rig's refusals arriving as the same kind of error with the rig's own words, and
an e-stop that no queue of commands can hold up."""

from __future__ import annotations

import shutil
import socket
import threading

import pytest

from rig.api.app import _status_of
from rig.store.errors import NotFoundError, StoreError
from rig.protocol import wire
from rig.api.channel import RigChannel, socket_dir
from rig.protocol.channel import COMMANDS, ESTOP, RemoteConflict, RemoteInvalid, RigUnavailable
from rig.sweep.channel import CommandServer, EstopServer
from rig.sweep.paths import NotFound, PathOutsideRoot
from rig.protocol.request import SweepRequest
from rig.sweep.runner import SweepConflict

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def channel_dir():
    d = socket_dir()
    yield d
    shutil.rmtree(d, ignore_errors=True)


class Rig:
    """A stand-in for the rig core's two entry points, recording what reached it."""

    def __init__(self):
        self.calls: list = []
        self.block = threading.Event()
        self.blocked = threading.Semaphore(0)
        self.estops = 0
        self.after: list = []
        self.raise_next: BaseException | None = None

    def handle(self, command):
        self.calls.append(command)
        if isinstance(command, wire.StatusQuery) and self.raise_next is None:
            self.blocked.release()
            self.block.wait(60)  # a command that takes its time (a diagnosis, a slow store)
            return {"late": True}
        if self.raise_next is not None:
            err, self.raise_next = self.raise_next, None
            raise err
        if isinstance(command, wire.StartSweep):
            return wire.StartResult(id=7)
        return {"op": command.op}

    def estop_now(self):
        self.estops += 1
        return wire.EstopResult(estop=True, aborted_sweep=3)

    def estop_after(self, result):
        self.after.append(result.aborted_sweep)


@pytest.fixture
def served(channel_dir):
    rig = Rig()
    commands = CommandServer(channel_dir / COMMANDS, rig.handle).start()
    estop = EstopServer(channel_dir / ESTOP, rig.estop_now, rig.estop_after).start()
    yield rig, RigChannel(channel_dir)
    rig.block.set()
    commands.close()
    estop.close()


def test_a_typed_call_goes_through_and_its_result_comes_back(served):
    rig, channel = served
    req = SweepRequest(frequencies_hz=[20, 50], commands_pct=[60], periods=8, label="x")
    assert channel.call(wire.StartSweep(request=req)) == {"id": 7}
    assert rig.calls[-1].request == req  # the whole request, typed, on the rig's side
    assert channel.call(wire.SweepCommand(op="abort", sweep_id=4)) == {"op": "abort"}
    assert rig.calls[-1] == wire.SweepCommand(op="abort", sweep_id=4)


@pytest.mark.parametrize("err,cls,status", [
    (SweepConflict("sweep 3 is still running; abort it or wait"), RemoteConflict, 409),
    (NotFound("there is no sweep 9"), NotFound, 404),
    (NotFoundError("/x.db", "read sweep 9", "there is no sweep 9"), NotFound, 404),
    (PathOutsideRoot("'..' leads out of the root"), PathOutsideRoot, 403),
    (StoreError("/x.db", "add run", "the disk is full; nothing of this operation was stored", "SQLITE_FULL"), StoreError, 507),
    (StoreError("/x.db", "add run", "the database is read-only", "SQLITE_READONLY"), StoreError, 503),
    (ValueError("not a rig error"), RuntimeError, 500),
])
def test_a_refusal_arrives_as_the_same_kind_with_the_rigs_words(served, err, cls, status):
    rig, channel = served
    rig.raise_next = err
    with pytest.raises(cls) as got:
        channel.call(wire.ResetPlc())
    if status != 500:
        assert str(got.value) == str(err)
        assert _status_of(got.value) == status
    else:
        assert "the rig process failed: ValueError: not a rig error" in str(got.value)


def test_a_malformed_line_is_refused_as_invalid(served, channel_dir):
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(channel_dir / COMMANDS))
        s.sendall(b'{"command": {"op": "launch"}}\n')
        reply = wire.Reply.model_validate_json(s.makefile("rb").readline())
    assert not reply.ok and reply.error.kind == wire.ErrorKind.invalid and "malformed" in reply.error.message
    with pytest.raises(RemoteInvalid):
        from rig.protocol.channel import raise_remote

        raise_remote(reply.error)


def test_the_estop_is_answered_while_every_command_is_held_up(served):
    """Twenty commands hang in the rig process; the e-stop still reaches its act and is answered."""
    rig, channel = served
    results = []
    threads = [threading.Thread(target=lambda: results.append(channel.call(wire.StatusQuery(), timeout=60)))
               for _ in range(20)]
    for t in threads:
        t.start()
    for _ in threads:
        assert rig.blocked.acquire(timeout=30)  # all twenty are inside the rig, none answered
    assert results == []
    got = channel.estop(timeout=30)
    assert got == wire.EstopResult(estop=True, aborted_sweep=3) and rig.estops == 1
    assert results == []  # the commands are still held; the e-stop did not wait for them
    rig.block.set()
    for t in threads:
        t.join(30)
    assert results == [{"late": True}] * 20
    assert rig.after == [3]  # the sweep was ended after the answer


def test_an_estop_without_a_rig_process_says_the_watchdog_acts(channel_dir):
    with pytest.raises(RigUnavailable, match="nothing was sent to the PLC.*watchdog zeroes the outputs") as got:
        RigChannel(channel_dir).estop()
    assert _status_of(got.value) == 503
    with pytest.raises(RigUnavailable):
        RigChannel(channel_dir).call(wire.StatusQuery())
