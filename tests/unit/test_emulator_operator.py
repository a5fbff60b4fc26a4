"""The person at the emulated rig: the actions typed on `rig emulator`'s stdin (rig/sim/operator.py),
and `rig commission --yes` saying every prompt it answers, so that its instructions reach the person."""

from __future__ import annotations

import io

import pytest

from rig.plc import interface as I
from rig.plc.commission_cli import _yes
from rig.sim.operator import ACTIONS, UnknownAction, apply, read_actions


class FakeRig:
    def __init__(self):
        self.estop_chain_open = False
        self.end_stop_open = False
        self.mode = "RUN"

    def set_cpu_mode(self, mode: str) -> None:
        self.mode = mode

    def status(self) -> I.StatusBlock:
        return I.decode_status(bytes(I.STATUS_SIZE))


def test_each_action_sets_the_input_a_person_would():
    rig = FakeRig()
    assert "OPEN" in apply(rig, "chain open") and rig.estop_chain_open is True
    assert "closed" in apply(rig, "  Chain   CLOSE \n") and rig.estop_chain_open is False  # case and spacing
    apply(rig, "endstop open")
    assert rig.end_stop_open is True
    apply(rig, "endstop close")
    assert rig.end_stop_open is False
    apply(rig, "mode stop")
    assert rig.mode == "STOP"
    apply(rig, "mode run")
    assert rig.mode == "RUN"
    assert "e-stop chain closed" in apply(rig, "status")
    listing = apply(rig, "help")
    assert all(name in listing for name in ACTIONS)
    assert apply(rig, "") is None and apply(rig, "   \n") is None and apply(rig, "# a note") is None


def test_an_unknown_line_is_named_with_the_known_actions():
    with pytest.raises(UnknownAction) as err:
        apply(FakeRig(), "chian open")
    assert "'chian open'" in str(err.value) and "chain open, chain close" in str(err.value) and "help" in str(err.value)


def test_the_reader_answers_each_line_and_stops_at_the_end_of_its_stream():
    rig, said, complaints = FakeRig(), [], []
    stream = io.BytesIO(b"chain open\nwhat now\n\xff\xfe\nchain close\n")  # a line that is no UTF-8 is just unknown
    read_actions(rig, stream, said.append, complaints.append)
    assert said == ["e-stop chain OPEN (I0.2 low)", "e-stop chain closed (I0.2 high)"]
    assert len(complaints) == 2 and "'what now'" in complaints[0] and "known:" in complaints[1]
    assert rig.estop_chain_open is False


def test_a_stream_that_cannot_be_read_ends_the_reader_quietly():
    class Unreadable(io.RawIOBase):
        def readline(self, size=-1):
            raise OSError(5, "Input/output error")  # a terminal of another process group

    said: list[str] = []
    read_actions(FakeRig(), Unreadable(), said.append, said.append)  # returns, raises nothing
    closed = io.BytesIO(b"chain open\n")
    closed.close()
    read_actions(FakeRig(), closed, said.append, said.append)
    assert said == []


def test_yes_prints_each_prompt_it_answers(capsys):
    assert _yes("OPEN the e-stop chain now (press an e-stop button), then answer yes") is True
    err = capsys.readouterr().err
    assert err == "[--yes] OPEN the e-stop chain now (press an e-stop button), then answer yes -> yes\n"
