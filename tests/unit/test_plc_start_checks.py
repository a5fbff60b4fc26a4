"""``PlcClient.start_run``'s own checks against a scripted PLC, without S7 (issue 17, ``make mutate``).

tests/integration/test_plc_upload_checks.py makes the emulated PLC disagree over S7; these pin what that
cannot reach in milliseconds: each refusal's exact words, the run parameters' bytes for a checksum
of 2**31 or more, the name of a failed write, a heartbeat that is only late, and a NO_HEARTBEAT
refusal at the last instant of the bound. The client's link, status and command are replaced on
the instance; its checks are the real ones.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest

from rig.plc import client as client_mod
from rig.plc import interface as I
from rig.plc.client import PlcClient
from rig.plc.errors import PlcCommandRejected, PlcProtocolError, PlcStateError, PlcStopMode, PlcVerifyError
from rig.plc.interface import Command, CommandResult, CpuMode, Fault, State, StatusBlock, StatusFlags

IDLE = StatusBlock(state=State.IDLE, fault=Fault.NONE, command_ack=0, command_result=CommandResult.OK,
                   cycle_count=10, run_id=4, sample_index=0, run_samples=0, checksum1=0, checksum2=0,
                   checksum_length=0, flags=StatusFlags.HEARTBEAT_OK, cpu_mode_word=int(CpuMode.RUN), out1=0,
                   out2=0, valve_mask=0, table_length=0, heartbeat_seen=1)


class Snap7Link:
    """The snap7 client under ``PlcClient._io``: records writes, or fails them."""

    def __init__(self, fail: Exception | None = None):
        self.writes: list[tuple[int, int, bytes]] = []
        self.fail = fail

    def db_write(self, db, start, data):
        if self.fail is not None:
            raise self.fail
        self.writes.append((db, start, bytes(data)))


def scripted(verified=(0x1234_5678, 4), mode=CpuMode.RUN, status=IDLE, link=None, beating=True):
    """A connected client whose PLC answers as scripted; ``cli.commands`` lists what it sent."""
    cli = PlcClient(poll_interval=0.001)
    cli._closed, cli._up = False, True
    cli._main.cli = link or Snap7Link()
    cli._verified = verified
    cli._hb_last_ok = client_mod.time.monotonic() if beating else -1e9
    cli.cpu_mode = lambda: mode
    cli.status = lambda: status
    cli._wait_heartbeat_seen = lambda before, deadline: None
    cli.commands = []

    def command(bits, timeout=None):
        cli.commands.append(bits)
        return dataclasses.replace(status, run_id=status.run_id + 1, state=State.HOMING)

    cli._command = command
    return cli


def test_without_a_verified_upload_start_says_so_word_for_word():
    with pytest.raises(PlcStateError) as exc:
        PlcClient().start_run(1, 100)
    assert str(exc.value) == "no verified table upload; call upload_tables() first"


def test_a_cpu_in_stop_refuses_start_word_for_word():
    cli = scripted(mode=CpuMode.STOP)
    with pytest.raises(PlcStopMode) as exc:
        cli.start_run("dual", 100)
    assert str(exc.value) == "cannot start a run: the PLC CPU is in STOP mode; put it in RUN first"
    assert cli.commands == [] and cli._main.cli.writes == []


@pytest.mark.parametrize("state", [State.HOMING, State.RUNNING])
def test_a_moving_plc_refuses_start_with_its_state(state):
    cli = scripted(status=dataclasses.replace(IDLE, state=state))
    with pytest.raises(PlcStateError) as exc:
        cli.start_run(3, 100)
    assert str(exc.value) == f"cannot start a run while the PLC is {state.name}"
    assert cli.commands == [] and cli._main.cli.writes == []


def test_the_run_parameters_are_written_as_the_control_db_lays_them_out():
    """INT mask, INT length, DINT samples, DWORD checksum (docs/plc-interface.md), big-endian; an
    Adler-32 of 2**31 or more is a DWORD, not a negative DINT."""
    cli = scripted(verified=(0x9ABC_DEF0, 1234))
    assert cli.start_run("valve2", 2**31 - 1) == 5
    expected = bytes.fromhex("0002" "04d2" "7fffffff" "9abcdef0")
    assert cli._main.cli.writes == [(I.DB_CONTROL, I.CTL_VALVE_MASK, expected)]
    assert struct.calcsize(">hhiI") == len(expected) and cli.commands == [Command.START]


def test_a_failed_parameter_write_is_named_and_sends_no_start():
    cli = scripted(link=Snap7Link(fail=RuntimeError("CLI : function refused by CPU")))
    with pytest.raises(PlcProtocolError) as exc:
        cli.start_run(1, 100)
    assert str(exc.value) == ("run parameters write: the PLC refused or sent an unexpected answer: "
                              "CLI : function refused by CPU")
    assert cli.commands == []


def test_a_heartbeat_stopped_on_purpose_refuses_start_without_waiting():
    cli = scripted(beating=False)
    cli.stop_heartbeat()
    cli.on_poll = lambda: pytest.fail("waited for a heartbeat that was stopped on purpose")
    with pytest.raises(PlcStateError) as exc:
        cli.start_run(1, 100)
    assert str(exc.value) == "cannot start a run: the heartbeat is not running"
    assert cli.commands == [] and cli._main.cli.writes == []


class Clock:
    """client_mod.time for one test: monotonic() stands where the test puts it; sleep() is free."""

    def __init__(self, t):
        self.t = t

    def monotonic(self):
        return self.t

    def sleep(self, s):
        pass


def test_a_no_heartbeat_refusal_at_the_last_instant_of_the_bound_is_the_answer(monkeypatch):
    clock = Clock(100.0)
    monkeypatch.setattr(client_mod, "time", clock)
    cli = scripted()
    deadline = 100.0 + cli.start_heartbeat_wait_s  # as start_run takes it, after the parameter write

    def refused_once(bits, timeout=None):
        cli.commands.append(bits)
        if len(cli.commands) == 1:
            clock.t = deadline  # the refusal comes back exactly at the bound
            raise PlcCommandRejected("PLC rejected START: NO_HEARTBEAT", CommandResult.NO_HEARTBEAT)
        return dataclasses.replace(IDLE, run_id=5, state=State.HOMING)

    cli._command = refused_once
    with pytest.raises(PlcCommandRejected) as exc:
        cli.start_run(1, 100)
    assert exc.value.result == CommandResult.NO_HEARTBEAT and cli.commands == [Command.START]


# ---------------------------------------------------------------- _command over a scripted DB image
class DbImage:
    """The snap7 client under ``PlcClient._io``: the control and status DBs as bytes."""

    def __init__(self, command_seq: int = 0, refuse: str | None = None, status=IDLE):
        self.dbs = {I.DB_CONTROL: bytearray(I.CONTROL_SIZE), I.DB_STATUS: bytearray(I.encode_status(status)),
                    I.DB_WAVEFORM: bytearray(I.WAVEFORM_SIZE)}
        self.dbs[I.DB_CONTROL][I.CTL_COMMAND_SEQ:I.CTL_COMMAND_SEQ + 2] = struct.pack(">h", command_seq)
        self.refuse = refuse  # "read DB, offset" or "write DB, offset" that fails
        self.writes: list[tuple[int, int, bytes]] = []

    def _check(self, what):
        if what == self.refuse:
            raise RuntimeError("CLI : function refused by CPU")

    def db_read(self, db, start, size):
        self._check(f"read {db},{start}")
        return bytearray(self.dbs[db][start:start + size])

    def db_write(self, db, start, data):
        self._check(f"write {db},{start}")
        self.writes.append((db, start, bytes(data)))
        self.dbs[db][start:start + len(data)] = data


def commanding(image: DbImage, **answer):
    """A client over ``image`` whose PLC acknowledges every command at once, with ``answer``'s fields."""
    cli = PlcClient(poll_interval=0.001)
    cli._closed, cli._up = False, True
    cli._main.cli = image
    answered = []

    def wait_status(what, done, timeout):  # the PLC acknowledges whatever sequence was written
        seq = struct.unpack_from(">h", image.dbs[I.DB_CONTROL], I.CTL_COMMAND_SEQ)[0]
        st = dataclasses.replace(IDLE, command_ack=seq, **answer)
        assert done(st)
        answered.append((what, seq, timeout))
        return st

    cli._wait_status = wait_status
    cli.answered = answered
    return cli


@pytest.mark.parametrize("in_db,expected", [(0, 1), (41, 42), (32767, 1), (-1, 32767)])
def test_a_command_writes_its_word_then_the_next_sequence_number_of_the_plcs_int(in_db, expected):
    image = DbImage(command_seq=in_db)
    cli = commanding(image)
    cli._command(Command.VERIFY)
    assert image.writes == [(I.DB_CONTROL, I.CTL_COMMAND, struct.pack(">h", int(Command.VERIFY))),
                            (I.DB_CONTROL, I.CTL_COMMAND_SEQ, struct.pack(">h", expected))]
    assert cli.answered == [("VERIFY command", expected, cli.command_timeout)]


@pytest.mark.parametrize("refuse,where", [
    (f"read {I.DB_CONTROL},{I.CTL_COMMAND_SEQ}", "command sequence read"),
    (f"write {I.DB_CONTROL},{I.CTL_COMMAND}", "START command"),
    (f"write {I.DB_CONTROL},{I.CTL_COMMAND_SEQ}", "START command"),
])
def test_a_refused_command_step_is_named(refuse, where):
    cli = commanding(DbImage(refuse=refuse))
    with pytest.raises(PlcProtocolError) as exc:
        cli._command(Command.START)
    assert str(exc.value) == f"{where}: the PLC refused or sent an unexpected answer: CLI : function refused by CPU"


def test_a_command_to_a_plc_that_no_longer_runs_the_program_names_the_command_and_writes_nothing():
    from rig.plc.errors import PlcProgramMismatch

    image = DbImage(status=dataclasses.replace(IDLE, magic=0x1234_5678))
    cli = commanding(image)
    cli.host, cli.port = "127.0.0.1", 10299
    with pytest.raises(PlcProgramMismatch) as exc:
        cli._command(Command.RESET)
    assert str(exc.value).startswith("RESET command: the PLC at 127.0.0.1:10299 no longer runs the EHES rig program: ")
    assert image.writes == []


def test_a_commands_own_timeout_is_the_one_waited():
    cli = commanding(DbImage())
    cli._command(Command.STOP, timeout=0.25)
    assert cli.answered == [("STOP command", 1, 0.25)]


@pytest.mark.parametrize("code,words", [
    (CommandResult.BAD_STATE, f"BAD_STATE ({I.RESULT_TEXT[CommandResult.BAD_STATE]})"),
    (99, "99 (code 99)"),  # a code this client does not know: its number, twice
])
def test_a_refused_command_says_what_the_plc_answered(code, words):
    cli = commanding(DbImage(), command_result=code)
    with pytest.raises(PlcCommandRejected) as exc:
        cli._command(Command.START)
    assert str(exc.value) == f"PLC rejected START: {words}; state IDLE" and exc.value.result == code


# ---------------------------------------------------------------- upload_tables over a scripted DB image
TABLE = [0, 1000, 0, -1000]
ADLER = I.table_checksum(np.array(TABLE, np.int16))


def test_an_upload_writes_both_tables_the_length_and_the_checksum_and_says_what_it_did():
    image = DbImage()
    cli = commanding(image, checksum1=ADLER, checksum2=ADLER, checksum_length=4)
    result = cli.upload_tables(TABLE)
    assert (result.length, result.checksum, result.write_requests) == (4, ADLER, 2)
    raw = struct.pack(">4h", *TABLE)
    assert image.writes[:4] == [(I.DB_WAVEFORM, I.WAV_TABLE1, raw), (I.DB_WAVEFORM, I.WAV_TABLE2, raw),
                                (I.DB_CONTROL, I.CTL_TABLE_LENGTH, struct.pack(">h", 4)),
                                (I.DB_CONTROL, I.CTL_EXPECTED_CHECKSUM, struct.pack(">I", ADLER))]
    assert cli._verified == (ADLER, 4)


@pytest.mark.parametrize("state", [State.HOMING, State.RUNNING])
def test_an_upload_while_moving_is_refused_with_the_state(state):
    image = DbImage(status=dataclasses.replace(IDLE, state=state))
    cli = commanding(image)
    with pytest.raises(PlcStateError) as exc:
        cli.upload_tables(TABLE)
    assert str(exc.value) == f"cannot upload while the PLC is {state.name}; stop the run first"
    assert image.writes == []


@pytest.mark.parametrize("refuse,where", [
    (f"write {I.DB_CONTROL},{I.CTL_TABLE_LENGTH}", "table length write"),
    (f"write {I.DB_CONTROL},{I.CTL_EXPECTED_CHECKSUM}", "checksum write"),
])
def test_a_refused_upload_step_is_named(refuse, where):
    cli = commanding(DbImage(refuse=refuse))
    with pytest.raises(PlcProtocolError) as exc:
        cli.upload_tables(TABLE)
    assert str(exc.value) == f"{where}: the PLC refused or sent an unexpected answer: CLI : function refused by CPU"
    assert cli._verified is None


def test_a_verification_that_fails_says_every_problem_in_one_line():
    cli = commanding(DbImage(), checksum1=ADLER, checksum2=0x0000_0001, checksum_length=4)
    with pytest.raises(PlcVerifyError) as exc:
        cli.upload_tables(TABLE)
    assert str(exc.value) == (f"table verification failed: table 2 checksum is 0x00000001 on the PLC, {ADLER:#010x} "
                              "sent; the two valves' tables differ; nothing will start")
    assert cli._verified is None
