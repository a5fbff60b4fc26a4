"""The interpreted SCL against its Python twin, cycle by cycle (tests/scl_twin.py compares every
output, DB102, DB103, DB104, FB100's and FB101's statics after every cycle and fails at the
first difference, naming the cycle, the field and both values).

Scripted traces walk each safety path and assert that they reached it (so a trace that never
got there cannot pass by comparing idle cycles); seeded random traces mix everything."""

from __future__ import annotations

import random
import struct
import zlib

import pytest

from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State
from tests.scl_twin import Module, Pair

CENTRE = 13824  # PIW260 counts of the centred piston (4-20 mA: 0..27648)


class Host:
    """The host's side of the interface, writing both programs' DB100/DB101."""

    def __init__(self, pair: Pair, tick0: int = 0):
        self.p = pair
        self.seq = 0
        self.hb = 0
        self.tick0 = tick0
        self.t = 0
        self.beating = True
        self.mod = Module()

    def tick(self) -> int:
        ms = self.tick0 + self.t
        return (ms - ms % 10) % I.TICK_MODULUS_MS

    def run(self, cycles: int, each=None) -> None:
        for _ in range(cycles):
            if self.beating and self.t % 100 == 0:
                self.hb = self.hb + 1 if self.hb < 32767 else 1
                self.p.write_int(I.CTL_HEARTBEAT, self.hb)
            if each is not None:
                each(self)
            self.p.step(self.tick(), self.mod)
            self.t += 1

    def table(self, counts, corrupt: bool = False) -> int:
        raw = struct.pack(f">{len(counts)}h", *counts)
        self.p.write_wave(I.WAV_TABLE1, raw)
        self.p.write_wave(I.WAV_TABLE2, raw)
        cs = zlib.adler32(raw)
        return cs ^ 1 if corrupt else cs

    def params(self, mask: int, length: int, run: int, checksum: int) -> None:
        self.p.write_ctrl(I.CTL_VALVE_MASK, struct.pack(">hhiI", mask, length, run, checksum))

    def command(self, bits: int) -> None:
        self.p.write_int(I.CTL_COMMAND, bits)
        self.seq = self.seq + 1 if self.seq < 32767 else 1
        self.p.write_int(I.CTL_COMMAND_SEQ, self.seq)

    def estop(self, on: bool) -> None:
        self.p.write_int(I.CTL_ESTOP, 1 if on else 0)

    @property
    def state(self) -> State:
        return self.p.twin.state

    @property
    def fault(self) -> Fault:
        return self.p.twin.fault


def sine(n: int, amp: int = 30000) -> list[int]:
    import math
    return [int(amp * math.sin(2 * math.pi * k / n)) for k in range(n)]


def walk(h: Host) -> None:
    """The piston moves a little every cycle (a run's transducer never reads frozen)."""
    h.mod.raw = CENTRE + (h.t % 40) - 20


@pytest.fixture
def host() -> Host:
    h = Host(Pair())
    h.run(120)  # OB100 takes the first beat as seen: START waits for the next
    return h


def test_a_run_plays_its_table_to_done_with_the_same_outputs(host):
    cs = host.table(sine(200))
    host.params(3, 200, 700, cs)
    host.command(Command.START)
    host.run(1500, walk)
    assert host.state == State.DONE and host.p.twin.sample_index == 700
    assert host.p.twin.run_id == 1


def test_the_watchdog_trips_when_the_heartbeat_stops(host):
    cs = host.table(sine(100))
    host.params(1, 100, 100000, cs)
    host.command(Command.START)
    host.run(300, walk)
    assert host.state == State.RUNNING
    host.beating = False
    host.run(700, walk)
    assert host.fault == Fault.WATCHDOG and host.p.twin.watchdog_tripped
    host.beating = True
    host.run(150)
    host.command(Command.RESET)
    host.run(10)
    assert host.state == State.IDLE and not host.p.twin.watchdog_tripped


def test_the_estop_latches_until_a_reset_after_its_release(host):
    cs = host.table(sine(100))
    host.params(2, 100, 100000, cs)
    host.command(Command.START)
    host.run(300, walk)
    host.estop(True)
    host.run(5)
    assert host.fault == Fault.ESTOP
    host.command(Command.RESET)
    host.run(5)
    assert host.p.twin.command_result == CommandResult.ESTOP_ACTIVE
    host.estop(False)
    host.command(Command.START)
    host.run(5)
    assert host.p.twin.command_result == CommandResult.BAD_STATE
    host.command(Command.RESET)
    host.run(5)
    assert host.state == State.IDLE
    host.p.write_int(I.CTL_COMMAND, int(Command.ESTOP))  # Command bit 2, a VAT table's e-stop
    host.run(5)
    assert host.fault == Fault.ESTOP
    host.mod.chain = False
    host.run(5)
    host.p.write_int(I.CTL_COMMAND, 0)
    host.command(Command.RESET)
    host.run(5)
    assert host.p.twin.command_result == CommandResult.CHAIN_OPEN
    host.mod.chain = True
    host.command(Command.RESET)
    host.run(5)
    assert host.state == State.IDLE and host.fault == Fault.NONE


def test_an_end_stop_faults_a_run(host):
    cs = host.table(sine(100))
    host.params(1, 100, 100000, cs)
    host.command(Command.START)
    host.run(300, walk)
    host.mod.es2 = False
    host.run(3, walk)
    assert host.fault == Fault.END_STOP


def test_homing_leaves_the_end_stop_it_started_on_and_centres(host):
    host.mod = Module(raw=27400, es1=False)  # + end, its switch open
    cs = host.table(sine(100))
    host.params(1, 100, 300, cs)
    host.command(Command.START)

    def towards_centre(h: Host) -> None:
        if h.state == State.HOMING and h.p.twin.out1 < 0:
            h.mod.raw = max(CENTRE, h.mod.raw - 40)
        h.mod.es1 = h.mod.raw < 26000
        if h.state == State.RUNNING:
            walk(h)
        elif h.mod.raw == CENTRE:
            h.mod.raw = CENTRE + (h.t % 4)
    host.run(1200, towards_centre)
    assert host.p.twin.run_id == 1 and host.state == State.DONE, (host.state, host.fault)


def test_homing_from_an_end_stop_that_never_releases_faults(host):
    host.mod = Module(raw=27400, es1=False)
    cs = host.table(sine(100))
    host.params(1, 100, 300, cs)
    host.command(Command.START)
    host.run(5100, lambda h: setattr(h.mod, "raw", 27400 - (h.t % 3)))
    assert host.fault == Fault.END_STOP


def test_sensor_frozen_overrun_diagnostic_checksum_and_restart_faults(host):
    for fault, act in ((Fault.SENSOR, lambda h: setattr(h.mod, "raw", 0x7FFF)),
                       (Fault.OVERRUN, lambda h: h.p.ob80()), (Fault.DIAGNOSTIC, lambda h: h.p.ob82()),
                       (Fault.CPU_RESTART, lambda h: h.p.restart()),
                       (Fault.POSITION_FROZEN, None), (Fault.CHECKSUM, "corrupt")):
        cs = host.table(sine(100), corrupt=act == "corrupt")
        host.params(1, 100, 100000, cs)
        host.command(Command.START)
        host.run(400 if act is not None else 200, walk if act is not None else None)
        if callable(act):
            act(host)
        host.run(300 if act is None else 3)
        assert host.fault == fault, (fault, host.fault)
        host.mod = Module()
        host.run(120)
        host.command(Command.RESET)
        host.run(5)


def test_verify_is_answered_and_times_out_when_ob1_starves(host):
    host.table(sine(2000))
    host.params(1, 2000, 1, 0)
    host.command(Command.VERIFY)
    host.run(40)
    assert host.p.twin.command_result == CommandResult.OK and host.p.twin.checksum_length == 2000
    host.p.ob1 = False
    host.command(Command.VERIFY)
    host.run(5010)
    assert host.p.twin.command_result == CommandResult.VERIFY_TIMEOUT


def test_the_heartbeat_across_the_time_tck_wrap(host):
    h = Host(Pair(), tick0=I.TICK_MODULUS_MS - 3000)
    cs = h.table(sine(100))
    h.params(1, 100, 100000, cs)
    h.run(120)
    h.command(Command.START)
    h.run(5000, walk)
    assert h.state == State.RUNNING
    h.beating = False
    h.run(600, walk)
    assert h.fault == Fault.WATCHDOG


# ---------------------------------------------------------------------- random traces
def random_trace(seed: int, cycles: int) -> Host:
    rng = random.Random(seed)
    h = Host(Pair(), tick0=rng.choice([0, rng.randrange(I.TICK_MODULUS_MS), I.TICK_MODULUS_MS - 2000]))
    length = rng.choice([1, 7, 100, 640, 2000])
    cs = h.table([rng.randrange(-32768, 32768) for _ in range(length)])
    h.params(rng.choice([1, 2, 3]), length, rng.randrange(1, 3000), cs)
    mode = "centre"
    estop = False
    for _ in range(cycles // 50):
        twin = h.p.twin
        if twin.state == State.FAULT and rng.random() < 0.5:  # a person clears it, mostly
            estop = estop and rng.random() < 0.3
            h.estop(estop)
            h.mod.chain = h.mod.chain or rng.random() < 0.8
            h.p.write_int(I.CTL_COMMAND, 0)
            if rng.random() < 0.5:
                mode = "centre"
                h.mod.es1 = h.mod.es2 = True
            h.beating = True
            h.command(Command.RESET)
        r = rng.random() if rng.random() < 0.5 else 1.0  # half the blocks quiet: runs get played
        if twin.state in (State.IDLE, State.DONE) and rng.random() < 0.3:
            h.command(Command.START)
        elif r < 0.25:
            h.command(rng.choice([Command.START] * 6 + [Command.STOP, Command.RESET, Command.VERIFY, Command.VERIFY,
                                 0, Command.START | Command.STOP, 0x20]))
        elif r < 0.28:
            estop = not estop
            h.estop(estop)
        elif r < 0.32:
            h.beating = not h.beating if h.beating else rng.random() < 0.7
        elif r < 0.50:
            mode = rng.choice(["centre", "centre", "walk", "walk", "end+", "end-", "leave", "leave", "code", "far", "stuck"])
        elif r < 0.52:
            h.mod.chain = not h.mod.chain
        elif r < 0.55:
            h.mod.es1, h.mod.es2 = rng.random() < 0.8, rng.random() < 0.8
        elif r < 0.62:
            length = rng.choice([1, 50, 100, 999, 2000, 2000, 0, 2001])
            cs = h.table([rng.randrange(-32768, 32768) for _ in range(max(1, min(length, 2000)))],
                         corrupt=rng.random() < 0.1)
            if rng.random() < 0.3:
                h.params(rng.choice([1, 2, 3, 3, 0, 4]), length, rng.choice([1, 500, 3000, 0, -5]), cs)
            else:
                h.params(rng.choice([1, 2, 3]), max(1, min(length, 2000)), rng.choice([1, 500, 3000]), cs)
        elif r < 0.64:
            rng.choice([h.p.ob80, h.p.ob82])()
        elif r < 0.65:
            h.p.restart()
        elif r < 0.67:
            h.p.ob1 = rng.random() < 0.7
        elif r < 0.68:
            h.p.write_int(I.CTL_COMMAND, rng.choice([0, int(Command.ESTOP)]))

        def each(hh: Host, mode=mode) -> None:
            m = hh.mod
            if mode == "centre":
                m.raw = CENTRE + rng.randrange(-60, 61)
            elif mode == "walk":
                m.raw = max(-200, min(28500, m.raw + rng.randrange(-40, 41)))
            elif mode == "end+":
                m.raw, m.es1 = 27400 + rng.randrange(-2, 3), False
            elif mode == "end-":
                m.raw, m.es2 = 300 + rng.randrange(-2, 3), False
            elif mode == "leave":
                m.raw += -30 if m.raw > CENTRE else 30
                m.es1, m.es2 = m.raw < 26000, m.raw > 1600
            elif mode == "stuck":
                pass
            elif mode == "code":
                m.raw = rng.choice([0x7FFF, -0x8000, CENTRE])
            else:
                m.raw = rng.choice([-32000, 32000, 30000, -5000])
        h.run(50, each)
    return h


@pytest.mark.parametrize("seed", range(6))
def test_random_traces_agree_cycle_by_cycle(seed):
    h = random_trace(seed, 4000)
    assert h.p.n >= 4000


# ---------------------------------------------------------------------- the emulator's chunks
def chunked_trace(seed: int, cycles: int) -> Host:
    """As ``random_trace``'s host, but the twin plays the emulator's chunks of up to 50 cycles.

    The heartbeat never stops here: the twin checks it once per chunk (with the chunk's one
    TIME_TCK), the SCL in every cycle, so a watchdog trip inside a chunk is seen at the next
    chunk by the twin (with the first cycle's tick) or for the whole chunk (with the last
    cycle's, as the emulator at time_scale >= 1 passes it); both agree again after the chunk."""
    rng = random.Random(seed)
    h = Host(Pair(), tick0=rng.choice([0, I.TICK_MODULUS_MS - 2000]))
    n = rng.choice([100, 640, 2000])
    h.params(rng.choice([1, 2, 3]), n, rng.choice([500, 3000]), h.table(sine(n)))
    last_beat = -1
    stuck = False
    while h.t < cycles:
        twin = h.p.twin
        if h.t // 100 != last_beat:
            last_beat = h.t // 100
            h.hb = h.hb + 1 if h.hb < 32767 else 1
            h.p.write_int(I.CTL_HEARTBEAT, h.hb)
        r = rng.random()
        if twin.state in (State.IDLE, State.DONE, State.FAULT) and r < 0.05:
            h.estop(False)
            h.command(rng.choice([Command.START, Command.RESET, Command.VERIFY]))
        elif r < 0.015:
            h.estop(True)
        elif r < 0.02:
            h.command(Command.STOP)
        elif r < 0.03:
            rng.choice([h.p.ob80, h.p.ob82, h.p.restart])()
        elif r < 0.05:
            h.mod = Module(es1=rng.random() < 0.7, es2=rng.random() < 0.7, chain=rng.random() < 0.8)
        elif r < 0.06:
            h.p.ob1 = not h.p.ob1
        elif r < 0.10:
            stuck = not stuck
        if twin.state == State.FAULT and rng.random() < 0.2:
            h.mod = Module()
        if not stuck:
            h.mod.raw = rng.choice([CENTRE + rng.randrange(-60, 61)] * 20 + [0x7FFF, 27400, 300])
        n = 50 if rng.random() < 0.9 else rng.randrange(1, 50)
        ticks = [h.tick0 + h.t + j for j in range(n)]
        k = h.p.step_chunk([(ms - ms % 10) % I.TICK_MODULUS_MS for ms in ticks], h.mod)
        h.t += k
    return h


@pytest.mark.parametrize("seed", range(8))
def test_the_emulators_chunks_play_what_the_scl_plays(seed):
    h = chunked_trace(seed, 6000)
    assert h.p.n >= 6000


def test_counters_across_their_wrap():
    """RunId and CycleCount at 2**31 - 1, the checksum job's sequence at 32767, OB80's count at
    32767: both programs are put into the same state (FB100's statics as a PG would modify them)
    and must wrap alike."""
    h = Host(Pair())
    h.run(120)
    cpu, twin = h.p.cpu, h.p.twin
    for name, attr, value in (("RunId", "run_id", 2**31 - 1), ("Cycles", "cycle_count", 2**31 - 30),
                              ("CsSeq", "_cs_seq", 32766)):
        cpu.set_field(110, name, value)
        setattr(twin, attr, value)
    for _ in range(32766):
        h.p.ob80()
    h.run(5)
    cs = h.table(sine(100))
    h.params(1, 100, 200, cs)
    h.command(Command.VERIFY)
    h.run(5)
    h.command(Command.START)
    h.run(600, walk)
    assert twin.run_id == -2**31 and twin._cs_seq == 1 and twin.state == State.DONE
    assert cpu.fields(102)["CycleCount"] < 0
    h.p.ob80()
    h.p.ob80()
    h.run(3)
    assert h.p.overruns == 0 and cpu.fields(102)["Overruns"] == 0


@pytest.mark.parametrize("raw", [24190, 24191, 24192, 24193])
def test_homing_from_an_end_stop_at_the_escape_boundary(raw):
    """HOMING_ESCAPE (20736 counts, raw 24192): an open switch at or beyond it is left, inside it faults."""
    h = Host(Pair())
    h.run(120)
    h.mod = Module(raw=raw, es1=False)
    h.params(1, 100, 300, h.table(sine(100)))
    h.command(Command.START)

    def leave(hh: Host) -> None:
        if hh.state == State.IDLE:  # START reads the position it was given
            return
        hh.mod.raw = max(CENTRE, hh.mod.raw - 20) + (hh.t % 3)  # moving, never frozen
        hh.mod.es1 = hh.mod.raw < raw - 200
    h.run(900, leave)
    inside = 2 * raw - 27648 < I.HOMING_ESCAPE_COUNTS
    assert h.fault == (Fault.END_STOP if inside else Fault.NONE) and h.p.twin.run_id == 1


def test_a_stuck_transducer_faults_a_chunked_run_in_the_cycle_the_scl_faults():
    """The twin's chunks end before the cycle in which the frozen-position rule can fault: the
    outputs go to 0 in the same cycle as the SCL's, not up to a chunk later."""
    h = Host(Pair())
    last_beat = -1

    def chunk(n: int) -> None:
        nonlocal last_beat
        if h.t // 100 != last_beat:
            last_beat = h.t // 100
            h.hb += 1
            h.p.write_int(I.CTL_HEARTBEAT, h.hb)
        ms = [h.tick0 + h.t + j for j in range(n)]
        h.t += h.p.step_chunk([m - m % 10 for m in ms], h.mod)

    for _ in range(10):
        chunk(50)
    h.params(1, 100, 100000, h.table(sine(100)))
    h.command(Command.START)
    for i in range(100):
        h.mod.raw = 20000 if h.state == State.RUNNING and i > 40 else CENTRE + (i % 7) * 3  # then stuck
        chunk(50)
    assert h.fault == Fault.POSITION_FROZEN


@pytest.mark.parametrize("module", [Module(raw=0x7FFF), Module(raw=-0x8000), Module(es2=False)])
def test_a_start_on_a_sensor_code_or_an_open_end_stop_faults_in_the_next_cycle_in_chunks_too(module):
    """START does not look at the position's code or the far switch; step 3 of the next cycle does.
    The twin's chunk after a START is that one cycle, so its homing output is not played on."""
    h = Host(Pair())
    h.run(120)
    h.params(1, 100, 300, h.table(sine(100)))
    h.mod = module
    h.command(Command.START)
    h.p.step_chunk([h.tick()] * 50, h.mod)
    h.p.step_chunk([h.tick()] * 50, h.mod)
    assert h.fault in (Fault.SENSOR, Fault.END_STOP)


@pytest.mark.parametrize("start, overlap", [(26000, 0), (1500, 0), (20000, 2212), (9000, 1500)])
def test_homing_in_a_closed_loop_with_spool_overlap(start, overlap):
    """The piston follows valve 1 (an integrator with a dead band, as a spool overlap): both
    programs' P controller, deadband compensation and its hysteresis must drive it alike, cycle by
    cycle, into the centred band and on into the run."""
    h = Host(Pair())
    h.run(120)
    h.mod = Module(raw=start)
    h.params(1, 100, 400, h.table(sine(100, 2000)))
    h.command(Command.START)
    pos = float(start)

    def plant(hh: Host) -> None:
        nonlocal pos
        u = hh.p.twin.out1
        drive = 0 if abs(u) <= overlap else u - overlap * (1 if u > 0 else -1)
        pos += drive / 400 + (0.3 if hh.t % 2 else -0.3)  # and a little noise: never frozen
        hh.mod.raw = int(round(pos))
    for _ in range(150):  # up to 15 s
        h.run(100, plant)
        if h.state != State.HOMING and h.state != State.RUNNING:
            break
    assert h.p.twin.run_id == 1 and h.fault == Fault.NONE and h.state == State.DONE, (h.state, h.fault)
