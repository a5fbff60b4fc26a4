"""Every check in the client's upload and start path, each shown to catch a PLC that disagrees.

The emulated CPU is made to misbehave in one precise way at a time (rig/sim/testing.py hooks):
the DB holds other data than was sent, the program sees other data than the DB holds, the
program reports another checksum length, a table is changed after verification, and the
program refuses START with each CommandResult. In every case nothing may start and the outputs
stay at 0 V.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import snap7

from rig.plc import interface as I
from rig.plc.errors import PlcCommandRejected, PlcFault, PlcStateError, PlcVerifyError
from rig.plc.interface import Command, CommandResult, Fault, State
from rig.sim.testing import (
    corrupt_table_writes,
    program_reads_tables,
    program_receives,
    program_reports,
    rig_session,
    wait_until,
)

N = 64
TABLE = (np.round(8000 * np.sin(2 * np.pi * np.arange(N) / N))).astype(np.int16)
TABLE_START = {1: I.WAV_TABLE1, 2: I.WAV_TABLE2}


@pytest.fixture(scope="module")
def session():
    with rig_session() as (emu, cli):
        yield emu, cli


@pytest.fixture
def rig(session):
    """The shared emulator and client, IDLE or DONE with no verified table; after the test, no hook left."""
    emu, cli = session
    st = cli.status()
    if st.state in (State.HOMING, State.RUNNING):
        cli.stop()
    if cli.status().state == State.FAULT:
        cli.reset()
    cli.upload_tables(np.zeros(4, np.int16))  # a clean upload ...
    with pytest.raises(PlcVerifyError):  # ... then a failed one: no verified table is left
        with corrupt_table_writes(emu, I.WAV_TABLE1, 0, 1):
            cli.upload_tables(np.zeros(4, np.int16))
    assert cli.status().state in (State.IDLE, State.DONE)
    yield emu, cli
    assert "_read_tables" not in vars(emu) and "status_block" not in vars(emu.program)
    assert "begin_cycle" not in vars(emu.program)


def _nothing_started(emu, cli, run_id_before: int, since_cycle: int) -> None:
    st = cli.status()
    assert st.run_id == run_id_before, "a run was accepted"
    assert st.state not in (State.HOMING, State.RUNNING)
    cyc, u1, u2 = emu.output_trace(since_cycle)
    assert not np.any(u1) and not np.any(u2), "the outputs left 0 V"
    with pytest.raises(PlcStateError, match="no verified table upload"):
        cli.start_run(3, 100)


def _recovers(emu, cli) -> None:
    """After the refusal, a clean upload and run work: nothing was left stuck."""
    if cli.status().state == State.FAULT:
        cli.reset()
    cli.upload_tables(TABLE)
    rid = cli.start_run(3, 2 * N)
    st = cli.wait_done(10.0)
    assert st.run_id == rid and st.state == State.DONE and st.sample_index == 2 * N


# --------------------------------------------------------------------- read-back
@pytest.mark.parametrize("table", [1, 2])
def test_read_back_mismatch_in_either_table_refuses_the_upload(rig, table):
    emu, cli = rig
    cli.upload_tables(TABLE)  # verified ...
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with corrupt_table_writes(emu, TABLE_START[table], 5, 1234):
        with pytest.raises(PlcVerifyError, match=rf"read-back of table {table} differs from what was sent at 1 samples, "
                                                 rf"first at sample 5: sent {int(TABLE[5])}, the PLC holds 1234; nothing will start"):
            cli.upload_tables(TABLE)
    _nothing_started(emu, cli, run_id, cycle)  # ... and the failed upload withdrew that verification


def test_read_back_reports_how_many_samples_differ(rig):
    emu, cli = rig
    srv = emu.server
    orig = srv._write_to_memory_area

    def zeroing(area, db, start, data):  # every write to the waveform DB arrives as zeros
        return orig(area, db, start, bytearray(len(data)) if db == I.DB_WAVEFORM else data)

    srv._write_to_memory_area = zeroing
    try:
        with pytest.raises(PlcVerifyError, match=rf"table 1 differs from what was sent at {np.count_nonzero(TABLE)} samples, first at sample 1:"):
            cli.upload_tables(TABLE)
    finally:
        srv._write_to_memory_area = orig


# --------------------------------------------------------------------- VERIFY checksums
@pytest.mark.parametrize("table", [1, 2])
def test_verify_checksum_mismatch_of_one_table_is_named(rig, table):
    emu, cli = rig
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_reads_tables(emu, {table: {3: 999}}):
        with pytest.raises(PlcVerifyError) as exc:
            cli.upload_tables(TABLE)
    msg = str(exc.value)
    other = 3 - table
    sent = I.table_checksum(TABLE)
    seen = TABLE.copy()
    seen[3] = 999
    assert f"table {table} checksum is {I.table_checksum(seen):#010x} on the PLC, {sent:#010x} sent" in msg
    assert f"table {other} checksum" not in msg
    assert "the two valves' tables differ" in msg
    assert "summed" not in msg
    assert msg.endswith("nothing will start")
    _nothing_started(emu, cli, run_id, cycle)


def test_verify_catches_both_tables_wrong_in_the_same_way(rig):
    """Equal but wrong checksums: only the comparison with the checksum sent can catch this."""
    emu, cli = rig
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_reads_tables(emu, {1: {0: -5}, 2: {0: -5}}):
        with pytest.raises(PlcVerifyError) as exc:
            cli.upload_tables(TABLE)
    msg = str(exc.value)
    assert "table 1 checksum is" in msg and "table 2 checksum is" in msg
    assert "the two valves' tables differ" not in msg
    _nothing_started(emu, cli, run_id, cycle)


def test_verify_checksum_length_alone_is_checked(rig):
    """Right checksums over a length the PLC reports wrongly: refused for the length alone."""
    emu, cli = rig
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_reports(emu, checksum_length=N + 1):
        with pytest.raises(PlcVerifyError) as exc:
            cli.upload_tables(TABLE)
    msg = str(exc.value)
    assert f"the PLC summed {N + 1} samples, not {N}" in msg
    assert "checksum is" not in msg
    _nothing_started(emu, cli, run_id, cycle)


def test_verify_over_a_shorter_table_than_sent_is_refused(rig):
    """The program reads another table length than the host wrote: length and checksums disagree."""
    emu, cli = rig
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_receives(emu, Command.VERIFY, table_length=N - 1) as fired:
        with pytest.raises(PlcVerifyError) as exc:
            cli.upload_tables(TABLE)
    assert fired, "the hook never saw the VERIFY command"
    msg = str(exc.value)
    assert f"the PLC summed {N - 1} samples, not {N}" in msg
    assert "table 1 checksum is" in msg and "table 2 checksum is" in msg
    _nothing_started(emu, cli, run_id, cycle)


def test_verify_refused_by_the_plc_leaves_no_verified_table(rig):
    emu, cli = rig
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_receives(emu, Command.VERIFY, table_length=0):
        with pytest.raises(PlcCommandRejected, match="PLC rejected VERIFY: BAD_TABLE_LENGTH") as exc:
            cli.upload_tables(TABLE)
    assert exc.value.result == CommandResult.BAD_TABLE_LENGTH
    _nothing_started(emu, cli, run_id, cycle)
    _recovers(emu, cli)


# --------------------------------------------------------------------- table changed after VERIFY
@pytest.mark.parametrize("table", [1, 2])
def test_a_table_changed_after_verification_faults_at_start_without_moving(rig, table):
    """Another host rewrites one sample between VERIFY and START: the PLC's homing checksum against
    the checksum the client sent with START catches it, and no sample is ever played."""
    emu, cli = rig
    cli.upload_tables(TABLE)
    raw = snap7.Client()
    raw.connect("127.0.0.1", I.RACK, I.SLOT, emu.port)
    try:
        raw.db_write(I.DB_WAVEFORM, TABLE_START[table] + 2 * 7, bytearray((-3).to_bytes(2, "big", signed=True)))
    finally:
        raw.disconnect()
    cycle = emu.cycle_count
    rid = cli.start_run(3, 4 * N)
    with pytest.raises(PlcFault, match="did not match the expected checksum") as exc:
        cli.wait_done(10.0, rid)
    st = exc.value.status
    assert st.state == State.FAULT and st.fault == Fault.CHECKSUM and st.run_id == rid
    assert st.sample_index == 0 and st.outputs_zero
    cyc, u1, u2 = emu.output_trace(cycle)
    assert cyc.size > I.HOMING_MIN_CYCLES and not np.any(u1) and not np.any(u2)
    assert all(r.run_id != rid for r in emu.runs)
    _recovers(emu, cli)


def test_a_table_the_program_sees_changed_after_verification_faults_at_start(rig):
    emu, cli = rig
    cli.upload_tables(TABLE)
    cycle = emu.cycle_count
    with program_reads_tables(emu, {2: {N - 1: 17}}):
        rid = cli.start_run(3, 4 * N)
        with pytest.raises(PlcFault, match="checksum"):
            cli.wait_done(10.0, rid)
    assert cli.status().fault == Fault.CHECKSUM
    cyc, u1, u2 = emu.output_trace(cycle)
    assert not np.any(u1) and not np.any(u2)
    _recovers(emu, cli)


# --------------------------------------------------------------------- START refused
START_REFUSALS = {
    # a limit switch trips in the cycle START arrives: the program is in FAULT, not IDLE
    CommandResult.BAD_STATE: dict(before=lambda prog: prog.raise_fault(Fault.END_STOP)),
    CommandResult.BAD_TABLE_LENGTH: dict(table_length=0),
    CommandResult.BAD_RUN_SAMPLES: dict(run_samples=0),
    CommandResult.BAD_VALVE_MASK: dict(valve_mask=0),
    # the program's clock is 10 s past the last heartbeat it saw, at every START: the client asks
    # again after a NO_HEARTBEAT refusal (a late beat on a busy host), within its bound, then raises
    CommandResult.NO_HEARTBEAT: dict(clock_offset=10.0, times=1000),
    CommandResult.BAD_COMMAND: dict(command=int(Command.START | Command.STOP)),
    CommandResult.ESTOP_ACTIVE: dict(estop=1),
    # the hardwired e-stop chain opens in the cycle START arrives (issue 26)
    CommandResult.CHAIN_OPEN: dict(inputs={"chain_ok": False}),
}


def test_every_command_result_has_a_start_refusal_case():
    # VERIFY_TIMEOUT answers a VERIFY, never a START (tests/unit/test_plc_program_safety.py)
    assert set(START_REFUSALS) == set(CommandResult) - {CommandResult.OK, CommandResult.VERIFY_TIMEOUT}


@pytest.mark.parametrize("result", sorted(START_REFUSALS), ids=lambda r: r.name)
def test_start_refused_by_the_plc_raises_and_plays_nothing(rig, result):
    emu, cli = rig
    cli.upload_tables(TABLE)
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_receives(emu, Command.START, **START_REFUSALS[result]) as fired:
        with pytest.raises(PlcCommandRejected) as exc:
            cli.start_run(3, 4 * N)
    assert fired, "the hook never saw the START command"
    assert exc.value.result == result
    assert f"PLC rejected START: {result.name} ({I.RESULT_TEXT[result]})" in str(exc.value)
    assert cli._run_in_flight is None
    with pytest.raises(PlcStateError, match="no run in flight"):
        cli.wait_done(1.0)
    st = wait_until(lambda: (s := cli.status()).command_ack == fired[-1] and s, 2.0, what="START acknowledged")
    assert st.command_result == result and st.run_id == run_id
    assert st.state in (State.IDLE, State.DONE, State.FAULT)
    cyc, u1, u2 = emu.output_trace(cycle)
    assert not np.any(u1) and not np.any(u2)
    _recovers(emu, cli)


# --------------------------------------------------------------------- START refused by the client
def test_start_in_fault_is_refused_by_the_client_with_the_fault(rig):
    emu, cli = rig
    cli.upload_tables(TABLE)
    emu.program.raise_fault(Fault.END_STOP)
    wait_until(lambda: cli.status().state == State.FAULT, 2.0, what="FAULT")
    with pytest.raises(PlcFault) as exc:
        cli.start_run(3, 4 * N)
    assert str(exc.value) == ("cannot start a run: the PLC is in fault "
                              f"({I.FAULT_TEXT[Fault.END_STOP]}); reset() first")
    assert exc.value.status.state == State.FAULT and exc.value.fault == Fault.END_STOP
    _recovers(emu, cli)


def test_start_without_a_running_heartbeat_is_refused_by_the_client(rig):
    emu, cli = rig
    cli.upload_tables(TABLE)
    run_id = cli.status().run_id
    cli.stop_heartbeat()
    try:
        wait_until(lambda: not cli.heartbeat_running, 2.0, what="heartbeat stopped")
        with pytest.raises(PlcStateError) as exc:
            cli.start_run(3, 4 * N)
        assert str(exc.value) == "cannot start a run: the heartbeat is not running"
        assert cli.status().run_id == run_id
    finally:
        cli.resume_heartbeat()
    wait_until(lambda: cli.heartbeat_running, 2.0, what="heartbeat back")
    _recovers(emu, cli)


# --------------------------------------------------------------------- START and the heartbeat
def test_one_late_heartbeat_refusal_is_asked_again_and_the_run_starts(rig):
    """The PLC refuses the first START with NO_HEARTBEAT (a beat late on a busy host); the client
    waits for a beat the PLC has seen and asks once more, within its bound."""
    emu, cli = rig
    cli.upload_tables(TABLE)
    run_id = cli.status().run_id
    with program_receives(emu, Command.START, clock_offset=10.0, times=1) as refused:
        hooked, starts = emu.program.begin_cycle, []
        seen = [emu.program.status_block().command_ack]

        def counting(ctrl, tick, tables, *rest):  # every new START command the program executes
            if ctrl.command_seq != seen[-1]:
                seen.append(ctrl.command_seq)
                if ctrl.command & Command.START:
                    starts.append(ctrl.command_seq)
            return hooked(ctrl, tick, tables, *rest)

        emu.program.begin_cycle = counting
        try:
            rid = cli.start_run(3, 2 * N)
        finally:
            emu.program.begin_cycle = hooked
    assert len(refused) == 1 and len(starts) == 2 and starts[0] == refused[0]  # refused once, then accepted
    assert rid == run_id + 1 and cli._run_in_flight == rid
    st = cli.wait_done(10.0, rid)
    assert st.state == State.DONE and st.sample_index == 2 * N and st.command_result == CommandResult.OK


def test_start_right_after_a_cpu_restart_waits_for_the_heartbeat_instead_of_being_refused(rig):
    """After STOP -> RUN the program takes START only once it has seen the heartbeat change again;
    the client waits for a later cycle that reports it, so the PLC never has to refuse."""
    emu, cli = rig
    cli.upload_tables(TABLE)
    emu.set_cpu_mode("STOP")
    wait_until(lambda: cli.cpu_mode() != I.CpuMode.RUN, 2.0, what="STOP seen")
    with program_receives(emu, Command.START, times=1000) as starts:
        emu.set_cpu_mode("RUN")
        wait_until(lambda: cli.cpu_mode() == I.CpuMode.RUN, 2.0, what="RUN seen")
        if cli.status().state == State.FAULT:
            cli.reset()
        rid = cli.start_run(3, 2 * N)
        st = cli.wait_done(10.0, rid)
    assert len(starts) == 1, "the PLC was sent a START it had to refuse"
    assert st.state == State.DONE and st.command_result == CommandResult.OK


def test_a_heartbeat_the_plc_never_sees_refuses_start_with_the_bound(rig):
    emu, cli = rig
    cli.upload_tables(TABLE)
    run_id, cycle = cli.status().run_id, emu.cycle_count
    with program_receives(emu, Command.START, times=1000) as starts:
        emu.program.heartbeat_ok = False
        orig = emu._control
        emu._control = lambda: dataclasses.replace(orig(), heartbeat=emu.program.heartbeat_seen)  # beats lost
        try:
            wait_until(lambda: not cli.status().flags & I.StatusFlags.HEARTBEAT_OK, 3.0, what="heartbeat lost")
            with pytest.raises(PlcStateError) as exc:
                cli.start_run(3, 2 * N)
        finally:
            del emu._control
    assert str(exc.value) == (f"cannot start a run: the PLC has not seen the host's heartbeat within "
                              f"{cli.start_heartbeat_wait_s:g} s")
    assert cli.start_heartbeat_wait_s == 2 * I.WATCHDOG_TIMEOUT_S and starts == []  # nothing was sent
    assert cli.status().run_id == run_id and cli._run_in_flight is None
    cyc, u1, u2 = emu.output_trace(cycle)
    assert not np.any(u1) and not np.any(u2)
    wait_until(lambda: cli.status().flags & I.StatusFlags.HEARTBEAT_OK, 3.0, what="heartbeat back")
    _recovers(emu, cli)
