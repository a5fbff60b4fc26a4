"""The emulated CPU 314 + rig + VIBXPERT, driven over real TCP with python-snap7's own Client."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import snap7

from rig.errors import ConfigError
from rig.model import command_table, expand_table
from rig.plc import interface as I
from rig.sim.cli import parse_effect
from rig.plc.client import PlcClient
from rig.plc.interface import CommandResult, Fault, State
from rig.vibxpert.parser import parse_export
from rig.sim.emulator import EmulatedPlc, describe_run
from rig.sim.testing import rig_session, wait_until

REPO = Path(__file__).resolve().parents[2]
SCL = REPO / "rig" / "plc" / "s7" / "ehes_rig.scl"


class Raw:
    """A bare snap7 client speaking the DB interface by hand (no PlcClient logic)."""

    def __init__(self, port):
        self.c = snap7.Client()
        self.c.connect("127.0.0.1", I.RACK, I.SLOT, port)
        self.seq = struct.unpack(">h", self.c.db_read(I.DB_CONTROL, I.CTL_COMMAND_SEQ, 2))[0]
        self.hb = 0

    def w(self, db, off, fmt, *v):
        self.c.db_write(db, off, bytearray(struct.pack(fmt, *v)))

    def beat(self):
        self.hb += 1
        self.w(I.DB_CONTROL, I.CTL_HEARTBEAT, ">h", self.hb)

    def tables(self, t1, t2):
        self.c.db_write(I.DB_WAVEFORM, I.WAV_TABLE1, bytearray(np.asarray(t1, ">i2").tobytes()))
        self.c.db_write(I.DB_WAVEFORM, I.WAV_TABLE2, bytearray(np.asarray(t2, ">i2").tobytes()))

    def command(self, bits):
        self.seq = I.next_seq(self.seq)
        self.w(I.DB_CONTROL, I.CTL_COMMAND, ">h", bits)
        self.w(I.DB_CONTROL, I.CTL_COMMAND_SEQ, ">h", self.seq)
        return self.seq

    def status(self):
        return I.decode_status(bytes(self.c.db_read(I.DB_STATUS, 0, I.STATUS_SIZE)))

    def wait_ack(self, seq, timeout=2.0):
        return wait_until(lambda: (s := self.status()).command_ack == seq and s, timeout, what=f"ack {seq}")

    def close(self):
        self.c.disconnect()


@pytest.fixture
def emu():
    e = EmulatedPlc(time_scale=0.0).start()
    yield e
    e.stop()


@pytest.fixture
def raw(emu):
    r = Raw(emu.port)
    yield r
    r.close()


def _arm(raw, table, mask, n, expected=None):
    raw.tables(table, table)
    cs = I.table_checksum(table) if expected is None else expected
    raw.w(I.DB_CONTROL, I.CTL_VALVE_MASK, ">hhiI", mask, len(table), n, cs)
    raw.beat()


# --------------------------------------------------------------------- the CPU as seen from snap7
def test_negotiates_pdu_240_and_reports_a_cpu_314(emu, raw):
    assert raw.c.get_pdu_length() == 240
    assert b"CPU 314" in raw.c.get_cpu_info().ModuleName
    assert raw.c.get_cp_info().MaxPduLength == 240
    assert raw.c.read_szl(0x0424, 0).Data[7] == I.CpuMode.RUN


def test_stop_mode_via_the_library_plc_stop_and_hot_start(emu, raw):
    raw.c.plc_stop()
    assert raw.c.read_szl(0x0424, 0).Data[7] == I.CpuMode.STOP
    time.sleep(0.02)  # a chunk already being computed when STOP arrived may still finish
    frozen = raw.status().cycle_count
    time.sleep(0.05)
    assert raw.status().cycle_count == frozen  # the program does not run in STOP
    raw.c.plc_hot_start()
    assert raw.c.read_szl(0x0424, 0).Data[7] == I.CpuMode.RUN
    wait_until(lambda: raw.status().cycle_count > frozen, 2.0, what="cycles after hot start")


# --------------------------------------------------------------------- state machine
def test_plays_the_table_with_zero_order_hold_for_exactly_run_samples(emu, raw):
    table = command_table(50, 80).counts  # 20 samples, one period
    n = 137
    _arm(raw, table, 1, n)
    seq = raw.command(I.Command.START)
    st = raw.wait_ack(seq)
    assert st.command_result == CommandResult.OK and st.run_id == 1
    wait_until(lambda: raw.status().state == State.DONE, 5.0, what="DONE")
    run_first = emu.runs[-1].first_cycle
    cyc, u1, u2 = emu.output_trace(run_first - 5)
    played = u1[(cyc >= run_first) & (cyc < run_first + n)]
    assert np.array_equal(played, expand_table(table, n))  # sample 0 in the first RUNNING cycle
    assert not np.any(u2)  # valve 2 masked
    assert not np.any(u1[cyc < run_first]) and not np.any(u1[cyc >= run_first + n])  # homing and after: 0
    assert emu.stepper.samples_played == n  # the model got exactly those samples


def test_homing_centres_the_piston_before_every_run(tmp_path):
    tab = command_table(20, 100)
    n = tab.run_samples(8)
    with rig_session(tmp_path, noise=False) as (emu, cli):
        cli.upload_tables(tab.counts)
        ids = []
        for _ in range(2):
            ids.append(cli.start_run(1, n))
            cli.wait_done(10)
        a = [parse_export(emu.wait_for_export(i)).values for i in ids]
        homing = [r.first_cycle for r in emu.runs]
    # the piston drifted during run 1, yet run 2 starts from the same centred state: identical records
    assert abs(emu.stepper.state[0]) > 1e-4
    assert np.allclose(a[0], a[1], rtol=0, atol=1e-9)
    assert homing[1] - homing[0] >= n + I.HOMING_MIN_CYCLES


def test_plc_refuses_to_play_tables_that_do_not_match_the_checksum(emu, raw):
    t1 = command_table(20, 50).counts
    t2 = t1.copy()
    t2[7] += 1
    raw.tables(t1, t2)
    raw.w(I.DB_CONTROL, I.CTL_VALVE_MASK, ">hhiI", 3, len(t1), 500, I.table_checksum(t1))
    raw.beat()
    raw.wait_ack(raw.command(I.Command.START))
    st = wait_until(lambda: (s := raw.status()).state == State.FAULT and s, 5.0, what="FAULT")
    assert st.fault == Fault.CHECKSUM
    assert st.checksum1 == I.table_checksum(t1) and st.checksum2 == I.table_checksum(t2)
    cyc, u1, u2 = emu.output_trace(0)
    assert not np.any(u1) and not np.any(u2)  # nothing was ever played


def test_command_validation_results(emu, raw):
    raw.tables([0, 1], [0, 1])
    raw.w(I.DB_CONTROL, I.CTL_VALVE_MASK, ">hhiI", 1, 2, 10, I.table_checksum([0, 1]))
    assert raw.wait_ack(raw.command(I.Command.START)).command_result == CommandResult.NO_HEARTBEAT
    raw.beat()
    assert raw.wait_ack(raw.command(I.Command.START | I.Command.STOP)).command_result == CommandResult.BAD_COMMAND
    raw.w(I.DB_CONTROL, I.CTL_VALVE_MASK, ">h", 0)
    assert raw.wait_ack(raw.command(I.Command.START)).command_result == CommandResult.BAD_VALVE_MASK
    raw.w(I.DB_CONTROL, I.CTL_VALVE_MASK, ">hhi", 1, 2001, 10)
    assert raw.wait_ack(raw.command(I.Command.START)).command_result == CommandResult.BAD_TABLE_LENGTH
    raw.w(I.DB_CONTROL, I.CTL_VALVE_MASK, ">hhi", 1, 2, 0)
    assert raw.wait_ack(raw.command(I.Command.START)).command_result == CommandResult.BAD_RUN_SAMPLES
    assert raw.status().run_id == 0 and raw.status().state == State.IDLE


def test_estop_bit_of_the_command_word_is_level_sensitive(emu, raw):
    raw.w(I.DB_CONTROL, I.CTL_COMMAND, ">h", int(I.Command.ESTOP))  # no new sequence number needed
    st = wait_until(lambda: (s := raw.status()).state == State.FAULT and s, 2.0, what="FAULT")
    assert st.fault == Fault.ESTOP and st.estop_active
    assert raw.wait_ack(raw.command(I.Command.RESET | I.Command.ESTOP)).command_result == CommandResult.ESTOP_ACTIVE
    st = raw.wait_ack(raw.command(I.Command.RESET))
    assert st.command_result == CommandResult.OK and st.state == State.IDLE and st.fault == Fault.NONE


def test_end_stop_faults_the_run_and_zeroes_outputs(emu, raw):
    table = np.full(10, 27648, np.int16)  # +10 V held: the piston runs into the end stop within ~0.5 s
    _arm(raw, table, 1, 1000)
    raw.wait_ack(raw.command(I.Command.START))

    def faulted():  # keep beating: on a busy machine the ~0.5 emulated s can take longer than the 500 ms watchdog
        raw.beat()
        return (s := raw.status()).state == State.FAULT and s

    st = wait_until(faulted, 5.0, what="FAULT")
    assert st.fault == Fault.END_STOP and st.outputs_zero
    assert 0 < st.sample_index < 1000
    assert emu.runs == []  # a faulted run leaves no export


@pytest.mark.serial
def test_time_scale_real_time_and_fast():
    with EmulatedPlc(time_scale=1.0) as emu:
        c0 = emu.wait_cycles(1)
        t0 = time.monotonic()
        emu.wait_cycles(1000)  # 1 s: a thread stall of a few 100 ms on a shared machine cannot halve it
        rate = (emu.cycle_count - c0) / (time.monotonic() - t0)
        assert 600 < rate < 1300  # cycles per wall second
    tab = command_table(20, 5)
    with rig_session(time_scale=0.0) as (emu, cli):
        cli.upload_tables(tab.counts)
        t0 = time.monotonic()
        cli.start_run(3, 10000)
        cli.wait_done(20)
        assert time.monotonic() - t0 < 10.0 * 0.8  # 10 s emulated, not paced to the wall clock (the speed is a bench figure)


# --------------------------------------------------------------------- VIBXPERT and configuration
def test_effects_switch_on_model_extensions(tmp_path):
    tab = command_table(20, 100)
    n = tab.run_samples(8)
    amps = {}
    for g in (1.0, 1.1):
        with rig_session(tmp_path / str(g), effects={"g_s": g}, noise=False) as (emu, cli):
            assert emu.params.sensor_gain == g
            cli.upload_tables(tab.counts)
            rid = cli.start_run(1, n)
            cli.wait_done(10)
            amps[g] = parse_export(emu.wait_for_export(rid)).harmonics(20, n * 1e-3, 8).amplitude()
    assert amps[1.1] / amps[1.0] == pytest.approx(1.1, rel=1e-6)


def test_export_noise_is_seeded_and_the_stated_size(tmp_path):
    tab = command_table(20, 100)
    n = tab.run_samples(8)
    recs = {}
    for name, noise in (("clean", False), ("noisy", True), ("again", True)):
        with rig_session(tmp_path / name, noise=noise, seed=7) as (emu, cli):
            cli.upload_tables(tab.counts)
            rid = cli.start_run(1, n)
            cli.wait_done(10)
            recs[name] = parse_export(emu.wait_for_export(rid)).values
    noise = recs["noisy"] - recs["clean"]
    expected = 0.005 * np.std(recs["clean"]) + 0.003
    assert np.std(noise) == pytest.approx(expected, rel=0.05)
    assert np.array_equal(recs["noisy"], recs["again"])  # same seed, same run id: same file


def test_run_ids_continue_after_existing_exports(tmp_path):
    (tmp_path / I.export_name(41)).write_text("old")
    with rig_session(tmp_path) as (emu, cli):
        cli.upload_tables([0, 100, 0, -100])
        assert cli.start_run(3, 8) == 42
        cli.wait_done(5)
        emu.wait_for_export(42)
    assert (tmp_path / I.export_name(41)).read_text() == "old"


def test_comment_inference():
    tab = command_table(25, 40)
    assert describe_run(tab.counts, 1, 5) == "f=25 Hz c=40 % valves=single"
    assert describe_run(tab.counts, 3, 5) == "f=25 Hz c=40 % valves=dual"
    assert describe_run(np.r_[tab.counts, np.zeros(40, np.int16)], 1, 5) == "run 000005"


# --------------------------------------------------------------------- one design: SCL and interface.py agree
def _scl_offsets(block: str) -> dict[str, int]:
    text = SCL.read_text()
    body = re.search(rf"DATA_BLOCK {block}\b.*?END_STRUCT", text, re.S).group(0)
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^\s*(\w+)\s*:\s*\w+;\s*//\s*DB[WD](\d+)", body, re.M)}


def _scl_constants() -> dict[str, int]:
    """Every ``NAME := literal;`` of the SCL's CONST sections (decimal, 16#, W#16#, DW#16#)."""
    out: dict[str, int] = {}
    for block in re.findall(r"^CONST\n(.*?)^END_CONST", SCL.read_text(), re.S | re.M):
        for name, lit in re.findall(r"\b([A-Z][A-Z0-9_]+) := ((?:D?W#)?16#[0-9A-F]+|\d+);", block):
            value = int(lit.split("#")[-1], 16) if "#" in lit else int(lit)
            assert out.setdefault(name, value) == value, f"{name} has two values in the SCL"
    return out


def test_scl_declares_the_interface_offsets_and_constants():
    ctl = _scl_offsets(f"DB{I.DB_CONTROL}")
    assert ctl == {"Command": I.CTL_COMMAND, "CommandSeq": I.CTL_COMMAND_SEQ, "Estop": I.CTL_ESTOP,
                   "Heartbeat": I.CTL_HEARTBEAT, "ValveMask": I.CTL_VALVE_MASK, "TableLength": I.CTL_TABLE_LENGTH,
                   "RunSamples": I.CTL_RUN_SAMPLES, "ExpectedChecksum": I.CTL_EXPECTED_CHECKSUM}
    st = _scl_offsets(f"DB{I.DB_STATUS}")
    names = {"State": "STATE", "Fault": "FAULT", "CommandAck": "COMMAND_ACK", "CommandResult": "COMMAND_RESULT",
             "CycleCount": "CYCLE_COUNT", "RunId": "RUN_ID", "SampleIndex": "SAMPLE_INDEX", "RunSamples": "RUN_SAMPLES",
             "Checksum1": "CHECKSUM1", "Checksum2": "CHECKSUM2", "ChecksumLength": "CHECKSUM_LENGTH", "Flags": "FLAGS",
             "CpuMode": "CPU_MODE", "Out1": "OUT1", "Out2": "OUT2", "ValveMask": "VALVE_MASK",
             "TableLength": "TABLE_LENGTH", "HeartbeatSeen": "HEARTBEAT_SEEN", "Overruns": "OVERRUNS",
             "ProgramVersion": "PROGRAM_VERSION", "Magic": "MAGIC"}
    assert st == {k: getattr(I, f"ST_{v}") for k, v in names.items()}
    assert max(st.values()) + 4 == I.STATUS_SIZE  # the last field is the DWORD Magic
    text = SCL.read_text()
    db102 = re.search(r"DATA_BLOCK DB102\b.*?END_DATA_BLOCK", text, re.S).group(0)
    assert f"ProgramVersion := {I.PROGRAM_VERSION};" in db102  # the DB's initial values carry the signature
    assert f"Magic := DW#16#{I.PROGRAM_MAGIC:08X};" in db102
    const = _scl_constants()
    for st_ in State:
        assert const[f"S_{st_.name}"] == st_.value
    for f in Fault:
        if f is not Fault.INTERNAL:
            assert const[f"F_{f.name}"] == f.value
    assert "F_INTERNAL" not in const  # the emulator's own failure code is not the program's
    for r in CommandResult:
        assert const[f"R_{r.name}"] == r.value
    for c in I.Command:
        assert const[f"C_{c.name}"] == c.value
    expected = {
        "PROGRAM_VERSION": I.PROGRAM_VERSION, "MAGIC": I.PROGRAM_MAGIC,
        "WATCHDOG_MS": I.WATCHDOG_MS, "CHECKSUM_WORDS": I.CHECKSUM_WORDS_PER_PASS,
        "HOMING_MIN": I.HOMING_MIN_CYCLES, "HOMING_MAX": I.HOMING_MAX_CYCLES,
        "HOMING_CENTRED": I.HOMING_CENTRED_CYCLES, "HOMING_TOL": I.HOMING_TOL_COUNTS,
        "HOMING_GAIN": I.HOMING_GAIN, "HOMING_CLAMP": I.HOMING_CLAMP_COUNTS,
        "HOMING_BAND": I.HOMING_BAND_COUNTS, "HOMING_DEADBAND": I.HOMING_DEADBAND_COUNTS,
        "HOMING_ESCAPE": I.HOMING_ESCAPE_COUNTS,
        "TRIGGER_CYCLES": I.TRIGGER_CYCLES, "AI_OVERFLOW": I.AI_OVERFLOW, "AI_UNDERFLOW": I.AI_UNDERFLOW & 0xFFFF,
        "MAX_TABLE": I.MAX_TABLE_SAMPLES, "ADLER_MOD": 65521,
        "MAX_COUNTS": I.MAX_COUNTS, "VERIFY_MAX": I.VERIFY_MAX_CYCLES, "HOMING_LEAVE_MAX": I.HOMING_LEAVE_MAX_CYCLES,
        "FROZEN_DRIVE": I.FROZEN_DRIVE_COUNTS, "FROZEN_CYCLES": I.FROZEN_CYCLES,
    }
    assert {k: const.get(k) for k in expected} == expected
    assert I.WATCHDOG_MS == I.WATCHDOG_TIMEOUT_S * 1000
    assert I.HOMING_CLAMP_COUNTS == round(27648 / 10)  # 1 V
    assert "OB35" in text and "ORGANIZATION_BLOCK OB80" in text and "ORGANIZATION_BLOCK OB1 " in text
    assert "ORGANIZATION_BLOCK OB82" in text  # a diagnostic interrupt (SM331 wire break) faults a run
    # every status flag the host decodes is set by the SCL with the same bit
    fb100 = re.search(r"FUNCTION_BLOCK FB100\b.*?END_FUNCTION_BLOCK", text, re.S).group(0)
    bits = {int(b, 16) for b in re.findall(r"flagsW := flagsW OR W#16#([0-9A-F]{4});", fb100)}
    assert bits == {int(f) for f in I.StatusFlags}
    assert f"DATA_BLOCK DB{I.DB_RUN_TABLES}" in text  # the PLC's own copy of the tables
    for ob in ("OB85", "OB86", "OB121", "OB122"):  # decided: not loaded, the CPU stops (docs/plc-interface.md)
        assert f"ORGANIZATION_BLOCK {ob}" not in text


def test_checksum_is_the_byte_wise_adler32_the_scl_computes():
    rng = np.random.default_rng(3)
    table = rng.integers(-27648, 27649, 2000).astype(np.int16)

    def scl_like(words):  # the SCL loop: two byte steps per INT, high byte first, reduce by subtraction
        a, b = 1, 0
        for w in words:
            u = int(w) & 0xFFFF
            for byte in (u >> 8, u & 0xFF):
                a += byte
                a -= 65521 if a >= 65521 else 0
                b += a
                b -= 65521 if b >= 65521 else 0
        return (b << 16) | a

    assert I.table_checksum(table) == scl_like(table) == zlib.adler32(table.astype(">i2").tobytes())
    assert I.table_checksum([0]) != I.table_checksum([-1])  # a 16-bit Fletcher sum would alias these


# --------------------------------------------------------------------- CLI
def test_effect_parsing_is_strict():
    assert parse_effect("tau=0.002") == ("valve_time_constant", 0.002)
    assert parse_effect("junction_loss=0.5") == ("junction_loss", 0.5)
    with pytest.raises(ConfigError, match="NAME=VALUE"):
        parse_effect("tau")
    with pytest.raises(ConfigError, match="not a number"):
        parse_effect("tau=fast")
    with pytest.raises(ConfigError, match="unknown model parameter"):
        parse_effect("warp=1")


def test_rig_emulator_command_serves_a_plc(tmp_path):
    from tests.stack import free_port  # a port no other xdist worker hands out

    port = free_port()
    rig = Path(sys.executable).with_name("rig")
    proc = subprocess.Popen([str(rig), "emulator", "--port", str(port), "--time-scale", "0", "--export-dir",
                             str(tmp_path), "--effect", "g2=0.9"], cwd="/", stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert f"127.0.0.1:{port}" in line and "valve2_gain_ratio=0.9" in line, (line, proc.poll())
        with PlcClient().connect("127.0.0.1", port) as cli:
            cli.upload_tables([0, 1000, 0, -1000])
            rid = cli.start_run(3, 40)
            assert cli.wait_done(10).run_id == rid
        wait_until(lambda: (tmp_path / I.export_name(rid)).exists(), 10, what="export from the CLI emulator")
    finally:
        proc.terminate()
        proc.wait(10)
    bad = subprocess.run([str(rig), "emulator", "--effect", "tau"], capture_output=True, text=True, cwd="/")
    assert bad.returncode == 2 and "NAME=VALUE" in bad.stderr and "Traceback" not in bad.stderr
