"""The SCL interpreter's speed on the rig program (rig/plc/scl/execute.py): 1 ms cycles per second
of one core while idle, while homing (OB1 copying and summing a 2000-sample table) and while
running, against the twin's cycle (rig/sim/program.py) fed the same way, one cycle per step.

``python -m bench scl``; real time is 1000 cycles/s.
"""

from __future__ import annotations

import math
import statistics
import struct
import time
import zlib

from rig.plc import interface as I
from rig.plc.interface import State
from rig.plc.scl.execute import Cpu
from rig.sim.program import Control, Inputs, PlcProgram
from rig.sim.scl_program import SOURCE

CENTRE = 13824
STATE_OFFSET = 12  # of FB100's State in DB110 (the checker's layout)
TABLE = [int(27000 * math.sin(2 * math.pi * k / 2000)) for k in range(2000)]
RAW = struct.pack(">2000h", *TABLE)


def _scl_phases(repeats: int = 3) -> dict[str, float]:
    rates: dict[str, list[float]] = {"idle": [], "homing": [], "running": []}
    for _ in range(repeats):
        cpu = Cpu.from_file(SOURCE)
        assert next(v for v in cpu.layout(110) if v.name == "State").offset == (STATE_OFFSET, 0)
        cpu.set_input_byte(0, 7)
        db = cpu.db
        db[I.DB_WAVEFORM][0:4000] = RAW
        db[I.DB_WAVEFORM][4000:8000] = RAW
        struct.pack_into(">hhhhhhiI", db[I.DB_CONTROL], 0, 1, 0, 0, 0, 3, 2000, 10**6, zlib.adler32(RAW))
        phase, t0, n, k, hb = "idle", time.process_time(), 0, 0, 0
        while k < 12000:
            if k % 100 == 0:
                hb += 1
                struct.pack_into(">h", db[I.DB_CONTROL], 6, hb)
            if k == 2000:
                struct.pack_into(">h", db[I.DB_CONTROL], 2, 1)  # START
            cpu.set_input_word(260, CENTRE + (k % 9) - 4)
            cpu.cycle(k - k % 10)
            k += 1
            n += 1
            state = struct.unpack_from(">h", db[110], STATE_OFFSET)[0]  # FB100's State
            now = {0: "idle", 1: "homing", 2: "running"}.get(state, "other")
            if now != phase:
                if phase in rates and n > 50:
                    rates[phase].append(n / (time.process_time() - t0))
                phase, t0, n = now, time.process_time(), 0
        if phase in rates:
            rates[phase].append(n / (time.process_time() - t0))
    return {p: statistics.median(v) for p, v in rates.items() if v}


def _twin_running(cycles: int = 10000) -> float:
    prog = PlcProgram(checksum_words_per_cycle=64)
    wave = bytearray(RAW + RAW)
    tables = lambda n: (bytes(wave[:2 * n]), bytes(wave[4000:4000 + 2 * n]))  # noqa: E731
    ctrl = Control(1, 0, 0, 0, 3, 2000, 10**6, zlib.adler32(RAW))
    prog.startup(ctrl, 0)
    t0, n = 0.0, 0
    for k in range(cycles + 3000):
        if k == 150:
            ctrl = Control(1, 1, 0, 1, 3, 2000, 10**6, zlib.adler32(RAW))
        if k % 100 == 0:
            ctrl = Control(ctrl.command, ctrl.command_seq, 0, k // 100 + 1, 3, 2000, 10**6, ctrl.expected_checksum)
        inputs = Inputs(position=2 * ((k % 9) - 4))
        prog.begin_cycle(ctrl, k - k % 10, tables, inputs)
        if prog.state == State.RUNNING and not t0:
            t0 = time.process_time()
        u1, u2 = prog.run_outputs(1)
        prog.end_cycles(1, int(u1[0]), int(u2[0]), tables)
        n += bool(t0)
    return n / (time.process_time() - t0)


def run() -> None:
    scl = _scl_phases()
    for phase, rate in scl.items():
        print(f"SCL interpreted, {phase:8s}: {rate:9,.0f} cycles/s ({rate / 1000:.0f}x real time)")
    twin = _twin_running()
    print(f"twin, one cycle per step, running: {twin:9,.0f} cycles/s; SCL/twin {scl.get('running', 0) / twin:.2f}")
