"""The interpreted SCL (rig/plc/scl/execute.py) and its Python twin (rig/sim/program.py) side by
side on one input trace, fed as the emulator feeds the twin (rig/sim/emulator.py, ``_step_chunk``
with one cycle per step), compared after every cycle.

Both see the same host writes (DB100, DB101), the same module inputs and the same OB80/OB82
events and warm restarts. The twin's engine sums 64 words per cycle (``checksum_words_per_cycle``)
because the interpreter runs one whole OB1 pass (FB101's 64 words) after each OB35.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.plc import interface as I
from rig.plc.interface import State
from rig.plc.scl.execute import Cpu
from rig.sim.program import Control, Inputs, PlcProgram

SCL = Path(__file__).resolve().parents[1] / "rig" / "plc" / "s7" / "ehes_rig.scl"

# FB100's statics (DB110) -> the twin's attribute
FB100_TWIN = {
    "State": "state", "FaultCode": "fault", "Ack": "command_ack", "Result": "command_result",
    "SeqSeen": "_seq_seen", "HbSeen": "heartbeat_seen", "HbTick": "_hb_tick", "HbEver": "_hb_ever",
    "HbOk": "heartbeat_ok", "WdTripped": "watchdog_tripped", "EstopActive": "estop_active",
    "ChainOpen": "chain_open", "Cycles": "cycle_count", "RunId": "run_id", "SampleIdx": "sample_index",
    "RunLen": "run_samples", "Mask": "valve_mask", "TabLen": "table_length", "Expected": "expected_checksum",
    "HomingLeft": "_homing_left", "HomingCentred": "_homing_centred", "HomingTime": "_homing_time",
    "TrigLeft": "_trigger_left", "HomingFrom": "_homing_from", "HomingSide": "_homing_side",
    "HomingOnStop": "_homing_on_stop", "HomingBoost": "_homing_boost", "CsJob": "_job", "CsSeq": "_cs_seq",
    "VerifySeq": "_verify_seq", "VerifyTime": "_verify_time", "OverrunsSeen": "_overruns_seen",
    "DiagSeen": "_diag_seen", "FrozenPos": "_frozen_pos", "FrozenTime": "_frozen_time", "Cs1": "checksum1",
    "Cs2": "checksum2", "CsDoneLen": "checksum_length", "Out1": "out1", "Out2": "out2", "Trigger": "trigger",
    "Enable": "enable",
}
# FB101's statics (DB111) -> the twin engine's
FB101_TWIN = {"Seq": "_seq", "Len": "_len", "Idx": "_idx", "Busy": "_busy", "Copy": "_copy"}
DB103_TWIN = {"ReqSeq": "req_seq", "ReqLen": "req_len", "DoneSeq": "done_seq", "DoneLen": "done_len",
              "Cs1": "cs1", "Cs2": "cs2", "ReqCopy": "req_copy"}


def scaled(raw: int) -> int:
    """OB35's scaling of the SM331's reading (the twin gets the position scaled)."""
    if raw in (0x7FFF, -0x8000):
        return raw
    return max(-32767, min(32766, 2 * raw - 27648))


@dataclass
class Module:
    raw: int = 13824  # PIW260 as an INT: 13824 is the centre
    es1: bool = True  # I0.0 NC
    es2: bool = True  # I0.1 NC
    chain: bool = True  # I0.2


class Mismatch(AssertionError):
    pass


def _norm(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    return int(v)


class Pair:
    def __init__(self, cpu: Cpu | None = None):
        self.cpu = cpu if cpu is not None else Cpu.from_file(SCL)
        self.twin = PlcProgram(checksum_words_per_cycle=64)
        self.ctrl = bytearray(I.CONTROL_SIZE)
        self.wave = bytearray(I.WAVEFORM_SIZE)
        self.overruns = 0
        self.diag = 0
        self.started = False
        self.n = 0
        self.ob1 = True

    # ------------------------------------------------------------------ the host and the events
    def write_ctrl(self, offset: int, data: bytes) -> None:
        self.ctrl[offset:offset + len(data)] = data
        self.cpu.db[I.DB_CONTROL][offset:offset + len(data)] = data

    def write_int(self, offset: int, value: int) -> None:
        self.write_ctrl(offset, struct.pack(">h", value))

    def write_wave(self, offset: int, data: bytes) -> None:
        self.wave[offset:offset + len(data)] = data
        self.cpu.db[I.DB_WAVEFORM][offset:offset + len(data)] = data

    def ob80(self) -> None:
        self.cpu.interrupt(80)
        self.overruns = 0 if self.overruns >= 32767 else self.overruns + 1

    def ob82(self) -> None:
        self.cpu.interrupt(82)
        self.diag = 0 if self.diag >= 32767 else self.diag + 1

    def restart(self) -> None:
        """STOP -> RUN: OB100 before the next cycle."""
        self.cpu.restart()
        self.started = False

    def _tables(self, length: int) -> tuple[bytes, bytes]:
        n = 2 * max(0, min(length, I.WAVEFORM_SIZE // 4))
        return bytes(self.wave[:n]), bytes(self.wave[I.WAV_TABLE2:I.WAV_TABLE2 + n])

    # ------------------------------------------------------------------ one cycle
    def step(self, tick: int, mod: Module) -> None:
        cpu, twin = self.cpu, self.twin
        cpu.ob1_passes = 1 if self.ob1 else 0
        cpu.set_input_byte(0, int(mod.es1) | int(mod.es2) << 1 | int(mod.chain) << 2)
        cpu.set_input_word(260, mod.raw)
        inputs = Inputs(position=scaled(mod.raw), end_stop1_ok=mod.es1, end_stop2_ok=mod.es2, chain_ok=mod.chain,
                        overruns=self.overruns, diag_events=self.diag)
        ctrl = Control.decode(bytes(self.ctrl))
        if not self.started:  # OB100, and the status it leaves (the emulator publishes it at once)
            cpu.start(tick)
            twin.startup(ctrl, tick, inputs)
            self.started = True
            self.compare()
        cpu.cycle(tick)
        twin.begin_cycle(ctrl, tick, self._tables, inputs)
        if twin.state == State.RUNNING:
            u1, u2 = twin.run_outputs(1)
            out = (int(u1[0]), int(u2[0]))
        elif twin.state == State.HOMING:
            out = (twin.homing_output, 0)
        else:
            out = (0, 0)
        twin.end_cycles(1, out[0], out[1], self._tables if self.ob1 else None)
        self.n += 1
        self.compare()

    def step_chunk(self, ticks: list[int], mod: Module) -> int:
        """The emulator's fast path (time_scale 0, inputs constant): the twin decides once and plays
        ``cycles_available(len(ticks))`` cycles; the interpreter runs them one by one with their own
        ticks. The per-cycle outputs the emulator would play must be the interpreter's; the rest is
        compared at the end of the chunk. Returns the cycles played."""
        cpu, twin = self.cpu, self.twin
        inputs = Inputs(position=scaled(mod.raw), end_stop1_ok=mod.es1, end_stop2_ok=mod.es2, chain_ok=mod.chain,
                        overruns=self.overruns, diag_events=self.diag)
        ctrl = Control.decode(bytes(self.ctrl))
        if not self.started:
            cpu.set_input_byte(0, int(mod.es1) | int(mod.es2) << 1 | int(mod.chain) << 2)
            cpu.set_input_word(260, mod.raw)
            cpu.start(ticks[0])
            twin.startup(ctrl, ticks[0], inputs)
            self.started = True
            self.compare(chunked=True)
        twin.begin_cycle(ctrl, ticks[0], self._tables, inputs)
        k = twin.cycles_available(len(ticks), inputs_constant=True)
        if twin.state == State.RUNNING:
            u1, u2 = twin.run_outputs(k)
        elif twin.state == State.HOMING:
            u1, u2 = np.full(k, twin.homing_output, np.int16), np.zeros(k, np.int16)
        else:
            u1 = u2 = np.zeros(k, np.int16)
        twin.end_cycles(k, u1[-1], u2[-1], self._tables if self.ob1 else None, outputs=(u1, u2))
        cpu.ob1_passes = 1 if self.ob1 else 0
        cpu.set_input_byte(0, int(mod.es1) | int(mod.es2) << 1 | int(mod.chain) << 2)
        cpu.set_input_word(260, mod.raw)
        for j in range(k):
            cpu.cycle(ticks[j])
            self.n += 1
            if (cpu.output_word(256), cpu.output_word(258)) != (int(u1[j]), int(u2[j])):
                self.differ(f"outputs in cycle {j + 1} of a chunk of {k}",
                            (cpu.output_word(256), cpu.output_word(258)), (int(u1[j]), int(u2[j])))
        self.compare(chunked=True)
        return k

    def differ(self, where: str, scl, twin) -> None:
        raise Mismatch(f"cycle {self.n}: {where}: SCL {scl!r}, twin {twin!r}")

    def compare(self, chunked: bool = False) -> None:
        """``chunked``: after a chunk, outside a homing or a run, the twin's frozen-position count
        is reset by its next ``begin_cycle`` (the SCL's in every idle cycle): not compared."""
        cpu, twin = self.cpu, self.twin
        if cpu.mode != "RUN":
            self.differ("CPU mode", f"{cpu.mode} ({cpu.stop_reason})", "RUN")
        for name, scl, tw in (("PQW256", cpu.output_word(256), twin.out1), ("PQW258", cpu.output_word(258), twin.out2),
                              ("PQB4", cpu.output_byte(4), twin.q4)):
            if scl != tw:
                self.differ(name, scl, tw)
        fb100 = cpu.fields(110)
        for scl_name, attr in FB100_TWIN.items():
            if chunked and scl_name in ("FrozenPos", "FrozenTime") and twin.state not in (State.HOMING, State.RUNNING):
                continue
            a, b = _norm(fb100[scl_name]), _norm(getattr(twin, attr))
            if scl_name in ("Cycles", "RunId"):
                b = I.wrap_dint(b)
            if a != b:
                self.differ(f"DB110.{scl_name} ({attr})", a, b)
        eng = twin.engine
        fb101 = cpu.fields(111)
        for scl_name, attr in FB101_TWIN.items():
            if _norm(fb101[scl_name]) != _norm(getattr(eng, attr)):
                self.differ(f"DB111.{scl_name} (engine.{attr})", fb101[scl_name], getattr(eng, attr))
        for k in ("1", "2") if fb101["Seq"] != 0 else ():  # before the first job: SCL 0, the twin Adler's 1
            a_b = (fb101["B" + k] << 16) | fb101["A" + k]
            if a_b != getattr(eng, "_a" + k):
                self.differ(f"DB111.B{k}:A{k} (engine._a{k})", hex(a_b), hex(getattr(eng, "_a" + k)))
        db103 = cpu.fields(103)
        want = {k: _norm(getattr(eng, a)) for k, a in DB103_TWIN.items()} | {"Overruns": self.overruns,
                                                                             "DiagEvents": self.diag}
        for k, v in want.items():
            if db103[k] != v:
                self.differ(f"DB103.{k}", db103[k], v)
        raw = I.encode_status(twin.status_block())
        if bytes(cpu.db[I.DB_STATUS]) != raw:
            scl_f, tw_f = cpu.fields(I.DB_STATUS), cpu.fields(I.DB_STATUS, raw)
            bad = [k for k in scl_f if scl_f[k] != tw_f[k]]
            self.differ(f"DB102.{bad[0] if bad else '?'}", scl_f.get(bad[0]) if bad else bytes(cpu.db[102]).hex(),
                        tw_f.get(bad[0]) if bad else raw.hex())
        db104 = bytes(cpu.db[I.DB_RUN_TABLES])
        copy = bytes(eng.copy1) + bytes(eng.copy2)
        if db104 != copy:
            off = next(i for i in range(len(copy)) if db104[i] != copy[i])
            self.differ(f"DB104 byte {off}", db104[off], copy[off])
