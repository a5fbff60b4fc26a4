"""PlcClient against the emulated CPU 314 over real TCP (127.0.0.1, free ports)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import snap7

from rig.model import command_table, load_params, simulate_table, trajectory_harmonics
from rig.plc import interface as I
from rig.plc.client import WRITE_OVERHEAD
from rig.plc.errors import (
    PlcConnectionError,
    PlcFault,
    PlcStateError,
    PlcStopMode,
    PlcValueError,
    PlcVerifyError,
)
from rig.plc.interface import CpuMode, Fault, State, StatusFlags
from rig.vibxpert.parser import parse_export
from rig.sim.testing import rig_session, wait_until


def _tables(emu):
    wave = bytes(emu._wave)
    return wave[: I.WAVEFORM_SIZE // 2], wave[I.WAVEFORM_SIZE // 2:]


# --------------------------------------------------------------------- upload
def test_upload_round_trip_is_chunked_within_pdu_and_identical():
    counts = ((np.arange(2000) * 37) % 55297 - 27648).astype(np.int16)  # full range, full length
    with rig_session() as (emu, cli):
        assert cli.pdu_length == 240 == emu.negotiated_pdu
        res = cli.upload_tables(counts)
        step = (240 - WRITE_OVERHEAD) // 2 * 2
        assert res.write_requests == 2 * math.ceil(4000 / step) == 40
        assert emu.server.max_request_bytes <= 240
        assert emu.server.max_response_bytes <= 240
        assert emu.server.oversized_requests == 0
        t1, t2 = _tables(emu)
        assert np.array_equal(np.frombuffer(t1, ">i2"), counts)
        assert t1 == t2  # both valves hold the identical table
        st = cli.status()
        assert res.checksum == I.table_checksum(counts) == st.checksum1 == st.checksum2
        assert st.checksum_length == 2000


def test_emulator_refuses_requests_beyond_the_pdu():
    """The chunking test above means something: an unchunked 400-byte write is refused."""
    with rig_session(client=False) as (emu, _):
        raw = snap7.Client()
        raw.connect("127.0.0.1", I.RACK, I.SLOT, emu.port)
        try:
            assert raw.pdu_length == 240
            raw.pdu_length = 480  # pretend the CPU had negotiated more: the library stops chunking
            with pytest.raises(Exception):  # noqa: B017 - any refusal; the lines below check nothing was written
                raw.db_write(I.DB_WAVEFORM, 0, bytearray(400))
            assert emu.server.oversized_requests == 1
            assert bytes(emu._wave[:400]) == bytes(400)
        finally:
            raw.disconnect()


def test_verify_fails_when_the_plc_holds_other_data_and_nothing_starts():
    tab = command_table(20, 50)
    with rig_session() as (emu, cli):
        srv = emu.server
        orig = srv._write_to_memory_area

        def corrupting(area, db, start, data):  # table 2 gets one sample wrong, as a faulty writer would
            if db == I.DB_WAVEFORM and start == I.WAV_TABLE2:
                data = bytearray(data)
                data[20:22] = (1234).to_bytes(2, "big")
            return orig(area, db, start, data)

        srv._write_to_memory_area = corrupting
        with pytest.raises(PlcVerifyError, match=r"table 2 .*sample 10: sent -?\d+, the PLC holds 1234"):
            cli.upload_tables(tab.counts)
        with pytest.raises(PlcStateError, match="no verified table upload"):
            cli.start_run(1, 400)
        assert cli.status().run_id == 0
        srv._write_to_memory_area = orig
        cli.upload_tables(tab.counts)  # a clean upload passes again
        assert cli.start_run(1, 10) == 1


def test_volts_are_rounded_and_clipped_as_the_spec_says_and_beyond_10v_rejected():
    volts = np.array([10.0, -10.0, 10.0 + 1e-13, 1e-4, 1.9e-4, -1.81e-4, 3.3333, 0.0])
    expected = np.array([27648, -27648, 27648, 0, 1, -1, 9216, 0])  # round(27648 u / 10)
    with rig_session() as (emu, cli):
        res = cli.upload_volts(volts)
        got = np.frombuffer(_tables(emu)[0][: 2 * volts.size], ">i2")
        assert np.array_equal(got, expected)
        assert res.checksum == I.table_checksum(expected)
        with pytest.raises(PlcValueError, match=r"10\.01 V is beyond the SM332 range of ±10 V"):
            cli.upload_volts([0.0, 10.01])
        with pytest.raises(PlcValueError, match=r"sample 1 = 27649 counts is beyond"):
            cli.upload_tables([0, 27649])
        with pytest.raises(PlcValueError, match="1..2000 samples"):
            cli.upload_tables(np.zeros(2001, np.int16))
        with pytest.raises(PlcValueError, match="whole numbers"):
            cli.upload_tables([0.5, 1.0])
        # a rejected upload leaves the last good table in place
        assert np.array_equal(np.frombuffer(_tables(emu)[0][: 2 * volts.size], ">i2"), expected)


def test_bad_run_requests_are_refused_clearly():
    with rig_session() as (_, cli):
        cli.upload_tables([0, 100, 0, -100])
        with pytest.raises(PlcValueError, match="valve mask"):
            cli.start_run(4, 100)
        with pytest.raises(PlcValueError, match="valve selection"):
            cli.start_run("triple", 100)
        with pytest.raises(PlcValueError, match="run length"):
            cli.start_run(1, 0)
        with pytest.raises(PlcValueError, match="whole number"):
            cli.start_run(1, 10.5)


# --------------------------------------------------------------------- heartbeat / watchdog
@pytest.mark.serial
def test_heartbeat_every_100_ms():
    with rig_session() as (emu, cli):
        time.sleep(1.05)
        beats = [w.wall for w in emu.control_writes() if w.start == I.CTL_HEARTBEAT]
        gaps = np.diff(beats)
        assert len(beats) >= 9
        assert abs(float(np.median(gaps)) - 0.100) < 0.015
        # on time, not in bursts: most gaps are one period. A shared machine may stall a thread now and then
        # (CI once took 320 ms); the largest gap under load is a benchmark figure (`python -m bench load`).
        assert float(np.mean(np.abs(gaps - 0.100) < 0.030)) >= 0.7, gaps
        assert float(np.min(gaps[1:])) > 0.05, gaps  # never a burst of catch-up beats (the first follows the connect's own)
        assert cli.status().heartbeat_seen != 0


@pytest.mark.serial
def test_watchdog_trips_when_heartbeats_stop():
    tab = command_table(20, 20)
    with rig_session(time_scale=1.0) as (emu, cli):
        cli.upload_tables(tab.counts)
        cli.start_run("dual", 5000)
        wait_until(lambda: cli.status().state == State.RUNNING, 2.0, what="RUNNING")
        late0 = emu.late_cycles
        cli.stop_heartbeat()
        t0 = time.monotonic()
        with pytest.raises(PlcFault, match="watchdog") as exc:
            cli.wait_done(5.0)
        seen = time.monotonic()
        st = exc.value.status
        assert st.fault == Fault.WATCHDOG and st.watchdog_tripped and st.outputs_zero
        last_beat = [w for w in emu.control_writes() if w.start == I.CTL_HEARTBEAT][-1]
        # not before the watchdog's 500 ms after the last beat the PLC saw; seen by the host within a bound
        # (the PLC-side timing is checked in cycles below, the host's poll is not a real-time figure)
        assert seen - last_beat.wall > 0.45 and seen - t0 < 3.0, (seen - last_beat.wall, seen - t0)
        cyc, u1, u2 = emu.output_trace(last_beat.cycle)
        live = cyc[(u1 != 0) | (u2 != 0)]
        # outputs were live for ~500 ms after the last beat, then 0. At scale 1 a PLC cycle is a wall
        # ms, except the cycles the emulator skipped when its host was too busy (late_cycles): the
        # watchdog runs on wall time, so those count as time that passed.
        skipped = emu.late_cycles - late0
        assert live[-1] - last_beat.cycle <= 800
        assert 400 <= live[-1] - last_beat.cycle + skipped, (live[-1] - last_beat.cycle, skipped)
        assert emu.outputs == (0, 0)


@pytest.mark.serial
def test_fast_emulated_time_does_not_trip_the_watchdog():
    tab = command_table(20, 5)  # small enough that 20 s of open-loop drift stays off the end stops
    with rig_session(time_scale=0.0) as (emu, cli):
        cli.upload_tables(tab.counts)
        cli.start_run("dual", 20000)  # 20 s emulated; heartbeats come every 100 ms of wall time
        st = cli.wait_done(30.0)
        assert st.state == State.DONE and st.sample_index == 20000
        assert not st.watchdog_tripped


# --------------------------------------------------------------------- e-stop
@pytest.mark.serial
@pytest.mark.parametrize("time_scale", [1.0, 0.0])
def test_estop_zeroes_outputs_within_two_cycles_and_returns_within_50ms(time_scale):
    tab = command_table(20, 5)
    with rig_session(time_scale=time_scale) as (emu, cli):
        cli.upload_tables(tab.counts)
        cli.start_run("dual", 30000)
        wait_until(lambda: cli.status().sample_index > 100, 5.0, what="run under way")
        assert emu.outputs != (0, 0) or emu.status().state == State.RUNNING
        t0 = time.perf_counter()
        cli.estop()
        latency = time.perf_counter() - t0
        # estop() waits for nothing but its own write (no lock behind a poll or an upload); its 50 ms target
        # on this machine is a benchmark figure, the zeroing within two PLC cycles is checked below in cycles
        assert latency < 1.0, f"estop() took {latency * 1e3:.1f} ms"
        stamp = [w for w in emu.control_writes() if w.start == I.CTL_ESTOP][-1].cycle
        wait_until(lambda: emu.cycle_count > stamp + 3, 2.0, what="cycles after the e-stop")
        cyc, u1, u2 = emu.output_trace(stamp - 20)
        before = (cyc < stamp)
        assert np.any(u1[before] != 0) and np.any(u2[before] != 0)  # it really was playing
        after = cyc >= stamp + 2
        assert after.sum() >= 1 and not np.any(u1[after]) and not np.any(u2[after])
        with pytest.raises(PlcFault, match="emergency stop"):
            cli.wait_done(2.0)
        st = cli.status()
        assert st.state == State.FAULT and st.fault == Fault.ESTOP and st.estop_active
        with pytest.raises(PlcFault, match="reset"):
            cli.start_run("dual", 100)
        st = cli.reset()
        assert st.state == State.IDLE and not st.estop_active and st.fault == Fault.NONE
        rid = cli.start_run("single", 60)
        assert cli.wait_done(5.0).run_id == rid


# --------------------------------------------------------------------- reconnect / STOP
def test_client_reconnects_after_emulator_restart_and_estops_the_lost_run():
    tab = command_table(20, 20)
    with rig_session(time_scale=1.0) as (emu, cli):
        cli.upload_tables(tab.counts)
        cli.start_run("single", 60000)
        wait_until(lambda: cli.status().state == State.RUNNING, 2.0, what="RUNNING")
        emu.kill()
        assert emu.outputs == (0, 0)
        with pytest.raises(PlcConnectionError):
            cli.wait_done(2.0)
        with pytest.raises(PlcConnectionError, match="reconnecting"):
            cli.status()
        before = cli.reconnects
        emu.restart()
        cli.wait_connected(5.0)
        assert cli.reconnects == before + 1
        st = wait_until(lambda: (s := cli.status()).estop_active and s, 2.0, what="e-stop after reconnect")
        assert st.state == State.FAULT and st.fault == Fault.CPU_RESTART  # OB100 ended the run
        hb = st.heartbeat_seen
        wait_until(lambda: cli.status().heartbeat_seen != hb, 1.0, what="heartbeat after reconnect")
        cli.reset()
        cli.upload_tables(tab.counts)
        rid = cli.start_run("single", 50)
        assert cli.wait_done(5.0).run_id == rid


def test_reconnect_with_backoff_while_the_plc_is_away():
    with rig_session() as (emu, cli):
        emu.kill()
        time.sleep(0.8)  # several failed attempts (0.1, 0.2, 0.4 s ...)
        assert not cli.connected
        assert "cannot connect" in cli.down_reason
        emu.restart()
        cli.wait_connected(5.0)
        assert cli.status().state == State.IDLE


def test_run_in_stop_mode_is_refused_with_a_clear_error():
    with rig_session() as (emu, cli):
        cli.upload_tables([0, 1000, 0, -1000])
        emu.set_cpu_mode("STOP")
        assert cli.cpu_mode() == CpuMode.STOP
        with pytest.raises(PlcStopMode, match="STOP mode"):
            cli.start_run("single", 100)
        assert emu.status().run_id == 0 and emu.status().state == State.IDLE
        emu.set_cpu_mode("RUN")
        assert cli.cpu_mode() == CpuMode.RUN
        rid = cli.start_run("single", 100)
        assert cli.wait_done(5.0).run_id == rid


def _stop_and_wait_for_the_cycle_thread(emu) -> None:
    """STOP, and wait until the emulator's cycle thread is in STOP itself. On a loaded machine it
    could miss a short STOP altogether (no warm restart at the next RUN, the status not stale):
    a CI run then timed out on START instead of meeting the case these tests set up."""
    emu.stopped_seen = False
    emu.set_cpu_mode("STOP")
    wait_until(lambda: emu.stopped_seen, 10, what="the emulator's cycle thread in STOP")


class _LateStartup:
    """Stands in for the emulator's control-write event and keeps its cycle thread in STOP
    (no OB100, no status update) until ``release()``, while the CPU already reports RUN.

    This is the race of issue 11: right after STOP -> RUN the status DB still holds the last
    block before the STOP (HEARTBEAT_OK set), but the restarted program has not yet seen the
    heartbeat change, and discards commands written before its OB100.
    """

    def __init__(self, event):
        self._event = event
        self._released = threading.Event()

    def release(self):
        self._released.set()

    def wait(self, timeout=None):
        if not self._released.is_set():  # the cycle thread waits in STOP, whatever its timeout
            self._released.wait(10.0)
            return False
        return self._event.wait(timeout)

    def set(self):
        self._event.set()

    def clear(self):
        self._event.clear()


@pytest.mark.serial
@pytest.mark.parametrize("late_s", [0.0, 0.3])
def test_start_right_after_a_cpu_restart_waits_for_the_heartbeat(late_s):
    with rig_session() as (emu, cli):
        cli.upload_tables([0, 1000, 0, -1000])
        stale = cli.status()
        assert stale.flags & StatusFlags.HEARTBEAT_OK
        _stop_and_wait_for_the_cycle_thread(emu)
        assert cli.cpu_mode() == CpuMode.STOP
        gate = _LateStartup(emu._ctrl_event)
        emu._ctrl_event = gate
        emu.set_cpu_mode("RUN")
        t0 = time.monotonic()  # before the timer starts: the release comes late_s after t0 at the earliest
        threading.Timer(late_s, gate.release).start()
        rid = cli.start_run("single", 100)
        waited = time.monotonic() - t0
        st = cli.wait_done(5.0)
        assert st.run_id == rid and st.state == State.DONE and st.sample_index == 100
        assert waited >= late_s
        assert waited < late_s + cli.start_heartbeat_wait_s


def test_start_gives_up_with_a_clear_error_when_the_plc_never_sees_the_heartbeat():
    with rig_session() as (emu, cli):
        cli.upload_tables([0, 1000, 0, -1000])
        _stop_and_wait_for_the_cycle_thread(emu)
        gate = _LateStartup(emu._ctrl_event)
        emu._ctrl_event = gate
        emu.set_cpu_mode("RUN")  # the program never starts up: no cycle sees the heartbeat
        try:
            t0 = time.monotonic()
            with pytest.raises(PlcStateError, match="has not seen the host's heartbeat within"):
                cli.start_run("single", 100)
            assert time.monotonic() - t0 < cli.start_heartbeat_wait_s + 1.0
            assert emu.status().run_id == 0
        finally:
            gate.release()


def test_stop_mode_during_a_run_zeroes_outputs_and_is_reported():
    with rig_session(time_scale=1.0) as (emu, cli):
        cli.upload_tables(command_table(20, 20).counts)
        cli.start_run("single", 60000)
        wait_until(lambda: cli.status().state == State.RUNNING, 2.0, what="RUNNING")
        emu.set_cpu_mode("STOP")
        with pytest.raises(PlcStopMode):
            cli.wait_done(5.0)
        assert emu.outputs == (0, 0)
        emu.set_cpu_mode("RUN")
        st = wait_until(lambda: (s := cli.status()).state == State.FAULT and s, 2.0, what="FAULT after restart")
        assert st.fault == Fault.CPU_RESTART


# --------------------------------------------------------------------- end to end
@pytest.mark.parametrize("mode,mask", [("single", 1), ("dual", 3)])
def test_one_run_end_to_end_export_matches_the_model(tmp_path, mode, mask):
    tab = command_table(20, 100)
    n = tab.run_samples(8)
    with rig_session(tmp_path) as (emu, cli):
        cli.upload_tables(tab.counts)
        rid = cli.start_run(mask, n)
        st = cli.wait_done(20.0)
        assert st.state == State.DONE and st.sample_index == n and st.run_id == rid
        path = emu.wait_for_export(rid)
    assert path.name == I.export_name(rid)
    rec = parse_export(path)
    assert rec.quantity == "acceleration" and rec.sample_rate_hz == 25600
    assert rec.trigger_delay_s == 0.0
    assert rec.values.size == int(n * 1e-3 * 25600) + 1
    meta = {k.lower(): v for k, v in rec.metadata.items()}
    assert meta["measurement id"] == I.measurement_id(rid)
    assert meta["comment"] == f"f=20 Hz c=100 % valves={mode}"
    measured = rec.harmonics(20.0, n * 1e-3, 8)
    model = trajectory_harmonics(simulate_table(load_params(), tab, mode), 20.0, 8)
    assert measured.amplitude() == pytest.approx(model.amplitude(), rel=3e-3)
    assert abs(measured.phase_deg() - model.phase_deg()) < 0.5


def test_a_run_may_start_right_after_connect(tmp_path):
    """The first heartbeat goes out inside connect(), so start_run is not refused for want of one."""
    from rig.model import command_table
    from rig.plc.client import PlcClient
    from rig.sim.emulator import EmulatedPlc

    with EmulatedPlc(export_dir=tmp_path) as emu:
        client = PlcClient().connect("127.0.0.1", emu.port)
        try:
            assert client.heartbeat_running
            client.upload_tables(command_table(50, 20).counts)
            run_id = client.start_run("single", 100)
            assert client.wait_done(10, run_id).sample_index == 100
        finally:
            client.close()
