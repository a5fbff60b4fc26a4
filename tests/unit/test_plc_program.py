"""The PLC program's twin (rig/sim/program.py) cycle by cycle: what the SCL does where a test can tell.

Each test names the SCL step it pins down. These run the pure state machine (no sockets), so they
can afford 10 000 cycles; tests/integration/test_plc_matrix.py and tests/integration/test_emulator.py drive it over S7.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rig.plc import interface as I
from rig.plc.interface import Command, CommandResult, Fault, State, StatusFlags
from rig.sim.program import Control, Inputs, PlcProgram, tick_age

TABLE = np.array([0, 1000, 0, -1000], np.int16)
RAW = TABLE.astype(">i2").tobytes()


def tables(length):
    return RAW[: 2 * length], RAW[: 2 * length]


class Bench:
    """One PlcProgram, its control DB and TIME_TCK, stepped like OB35 (1 ms per cycle)."""

    def __init__(self, tick0: int = 0, **kw):
        self.prog = PlcProgram(**kw)
        self.tick = tick0 % I.TICK_MODULUS_MS
        self.ctrl = Control(0, 0, 0, 0, 1, len(TABLE), 10, I.table_checksum(TABLE))
        self.inputs = Inputs()
        self.beating = True
        self.tables = tables  # DB101 as the program reads it
        self.jitter = False  # a live transducer: the reading flickers by one count every other cycle
        self.outputs: list[tuple[int, int, bool]] = []
        self.n = 0

    def beat(self):
        self.set(heartbeat=self.ctrl.heartbeat % 32767 + 1)
        self.last_beat = self.tick

    def set(self, **kw):
        self.ctrl = dataclasses.replace(self.ctrl, **kw)

    def command(self, bits: Command):
        self.set(command=int(bits), command_seq=I.next_seq(self.ctrl.command_seq))
        return self.ctrl.command_seq

    def cycle(self, n: int = 1):
        """``n`` single cycles (k = 1 each); the host beats every 100 ms while ``beating``."""
        for _ in range(n):
            if self.beating and self.n % 100 == 0:
                self.beat()
            inputs = self.inputs
            if self.jitter:
                inputs = dataclasses.replace(inputs, position=inputs.position + self.n % 2)
            self.prog.begin_cycle(self.ctrl, self.tick, self.tables, inputs)
            assert self.prog.cycles_available(1) == 1
            out1 = self.prog.homing_output if self.prog.state == State.HOMING else (
                int(TABLE[self.prog.sample_index % len(TABLE)]) if self.prog.state == State.RUNNING else 0)
            self.prog.end_cycles(1, out1, 0, self.tables)
            self.outputs.append((out1, 0, self.prog.trigger))
            self.tick = (self.tick + 1) % I.TICK_MODULUS_MS
            self.n += 1
        return self.prog

    def until(self, pred, limit: int):
        for i in range(limit):
            if pred(self.prog):
                return i
            self.cycle()
        raise AssertionError(f"not within {limit} cycles: state {self.prog.state!r}, fault {self.prog.fault!r}")

    def start(self):
        self.cycle(2)  # a first heartbeat
        seq = self.command(Command.START)
        self.cycle()
        assert self.prog.command_ack == seq and self.prog.command_result == CommandResult.OK
        assert self.prog.state == State.HOMING
        return seq


# ---------------------------------------------------------------- 1. TIME_TCK wraps at 2**31 ms
def test_tick_age_is_taken_modulo_2_31():
    top = I.TICK_MODULUS_MS
    assert tick_age(5, top - 5) == 10
    assert tick_age(top - 5, 5) == top - 10  # a tick from "the future" is very old, never young
    assert tick_age(500, 0) == 500


def test_a_heartbeat_that_stops_just_before_the_wrap_still_trips_the_watchdog():
    """The old `now - HbTick <= 500` was negative after the wrap, so a stale heartbeat read OK."""
    b = Bench(tick0=I.TICK_MODULUS_MS - 1200)
    b.set(run_samples=10**6)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 2000)
    b.until(lambda p: b.tick == I.TICK_MODULUS_MS - 300, 2000)
    b.beating = False
    b.until(lambda p: p.state == State.FAULT, 2000)
    assert b.last_beat >= I.TICK_MODULUS_MS - 400 and b.tick < 1000, "the watchdog must trip after the wrap"
    assert tick_age(b.tick - 1, b.last_beat) == I.WATCHDOG_MS + 1  # the first cycle more than 500 ms after it
    assert b.prog.fault == Fault.WATCHDOG and b.prog.watchdog_tripped


def test_a_live_heartbeat_across_the_wrap_keeps_running():
    b = Bench(tick0=I.TICK_MODULUS_MS - 300)
    b.set(run_samples=3000)
    b.start()
    b.until(lambda p: p.state == State.DONE, 4000)
    assert b.prog.fault == Fault.NONE and b.tick < 5000  # crossed the wrap


def test_a_stale_heartbeat_stays_stale_until_it_changes():
    """After the watchdog limit the program forgets the heartbeat: no aliasing 2**31 ms later."""
    b = Bench()
    b.cycle(2)
    b.beating = False
    b.cycle(600)
    assert not b.prog.heartbeat_ok
    b.tick = b.last_beat + 50  # TIME_TCK 2**31 ms later reads the same as 50 ms after the last beat
    b.cycle()
    assert not b.prog.heartbeat_ok
    b.beat()
    b.cycle()
    assert b.prog.heartbeat_ok


# ---------------------------------------------------------------- 6. homing: the P controller
@pytest.mark.parametrize("position,expected", [
    (0, 0), (100, -400), (-100, 400), (138, -552), (-138, 552),  # inside half the tolerance: the P law alone
    (139, -556), (-277, 1108),  # homing that starts inside the tolerance: no deadband compensation (hysteresis)
    (278, -2765), (-278, 2765),  # outside it: 4 * 278 + 2212 (deadband compensation) = 3324, clamped to 1 V
    (691, -2765), (692, -2765), (10000, -2765),
    (-9000, 2765),  # -4 * -9000 = 36000: in INT arithmetic it wraps to -29536 and drives into the end stop
    (-32000, 2765), (32000, -2765),
])
def test_homing_output_is_the_clamped_p_controller(position, expected):
    b = Bench()
    b.inputs = Inputs(position=position)
    b.start()
    assert b.prog.homing_output == expected
    b.cycle(5)
    assert {o[0] for o in b.outputs[-5:]} == {expected} and all(o[1] == 0 for o in b.outputs)


def test_homing_waits_for_50_centred_cycles_after_the_minimum():
    b = Bench()
    b.inputs = Inputs(position=I.HOMING_TOL_COUNTS + 1)
    b.start()
    b.cycle(149)  # 150 homing cycles off-centre: well past HOMING_MIN, still homing
    assert b.prog.state == State.HOMING
    b.inputs = Inputs(position=-I.HOMING_TOL_COUNTS)
    n = b.until(lambda p: p.state == State.RUNNING, 100)
    assert n == I.HOMING_CENTRED_CYCLES + 1  # 50 consecutive centred homing cycles, then the first RUNNING one
    b.inputs = Inputs(position=I.HOMING_TOL_COUNTS + 1)  # once running, the position no longer matters
    b.cycle(3)
    assert b.prog.state == State.RUNNING


def test_homing_needs_the_minimum_even_when_centred():
    b = Bench()
    b.start()
    n = b.until(lambda p: p.state == State.RUNNING, 500)
    assert n == I.HOMING_MIN_CYCLES  # START's cycle is the first of 100 homing cycles, then RUNNING


def test_homing_times_out_when_the_piston_never_centres():
    b = Bench()
    b.inputs = Inputs(position=3000)  # a stuck valve, or a transducer with an offset
    b.jitter = True  # a live transducer (a frozen one faults earlier: test_plc_program_safety.py)
    b.start()
    b.until(lambda p: p.state == State.FAULT, I.HOMING_MAX_CYCLES + 10)
    assert b.prog.fault == Fault.HOMING_TIMEOUT
    homing = [o[0] for o in b.outputs[2:]]
    assert len(homing) == I.HOMING_MAX_CYCLES + 1 and set(homing[:-1]) == {-2765} and homing[-1] == 0


@pytest.mark.parametrize("position", [I.AI_OVERFLOW, I.AI_UNDERFLOW])
def test_sm331_overflow_and_underflow_fault_a_run_and_are_not_centred(position):
    b = Bench()
    b.inputs = Inputs(position=position)
    b.start()  # START is accepted (no check in IDLE); the next cycle faults
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.SENSOR and b.outputs[-1][0] == 0
    b2 = Bench()
    b2.start()
    b2.until(lambda p: p.state == State.RUNNING, 500)
    b2.inputs = Inputs(position=position)
    b2.cycle()
    assert b2.prog.fault == Fault.SENSOR and b2.outputs[-1][:2] == (0, 0)


def test_the_sensor_codes_do_not_fault_an_idle_program():
    b = Bench()
    b.inputs = Inputs.on_end_stop(I.AI_UNDERFLOW)
    b.cycle(5)
    assert b.prog.state == State.IDLE and b.prog.fault == Fault.NONE


def test_spool_overlap_cannot_stall_homing_outside_half_the_tolerance():
    """The P law alone gave 4 * 552 = 2208 counts 1 mm off centre, inside a 0.08 mm (0.8 V) overlap:
    the piston stalled there and homing timed out. Outside HOMING_TOL / 2 the output is now at
    least 2212 + 4 * 139 counts, above any overlap below the 1 V clamp."""
    for pos in range(I.HOMING_BAND_COUNTS + 1, 3 * I.HOMING_TOL_COUNTS, 7):
        for sign in (1, -1):
            b = Bench()
            b.inputs = Inputs(position=sign * 5000)  # coming from outside the tolerance: compensation on
            b.start()
            b.inputs = Inputs(position=sign * pos)
            b.cycle()
            assert b.prog.homing_output == -sign * min(I.HOMING_GAIN * pos + I.HOMING_DEADBAND_COUNTS,
                                                       I.HOMING_CLAMP_COUNTS)
            assert abs(b.prog.homing_output) >= I.HOMING_DEADBAND_COUNTS + I.HOMING_GAIN * (I.HOMING_BAND_COUNTS + 1) - 3
    assert I.HOMING_BAND_COUNTS < I.HOMING_TOL_COUNTS  # it stops compensating inside the tolerance: centred there


def test_the_deadband_compensation_has_hysteresis():
    """On outside HOMING_TOL, off again only inside HOMING_TOL / 2, and on again only outside HOMING_TOL:
    between the two the output depends on where the piston came from, so a late SM331 reading
    near the band's edge cannot toggle the full 0.8 V on and off every few cycles."""
    b = Bench()
    b.inputs = Inputs(position=1000)
    b.start()
    seen = []
    for pos in (200, 139, 138, 139, 200, 277, 278, 200):
        b.inputs = Inputs(position=pos)
        b.cycle()
        seen.append(b.prog.homing_output)
    assert seen == [-2765, -2765, -552, -556, -800, -1108, -2765, -2765]


def test_homing_leaves_an_open_end_stop_it_started_on_beyond_the_escape_position():
    b = Bench()
    b.set(run_samples=5)
    b.inputs = Inputs.on_end_stop(25000)  # the piston sits on the + limit switch
    b.start()
    assert b.prog.homing_output == -I.HOMING_CLAMP_COUNTS  # towards the centre
    b.cycle(20)
    assert b.prog.state == State.HOMING and b.prog.fault == Fault.NONE
    b.inputs = Inputs.on_end_stop(25000 + I.HOMING_TOL_COUNTS)  # not further out than that
    b.cycle(5)
    assert b.prog.state == State.HOMING
    b.inputs = Inputs(position=24000)  # off the switch
    b.cycle(5)
    b.inputs = Inputs(position=0)
    b.until(lambda p: p.state == State.DONE, 2000)
    assert b.prog.fault == Fault.NONE


@pytest.mark.parametrize("start,later", [
    (25000, 25000 + I.HOMING_TOL_COUNTS + 1),  # driven further out: valve 1 inverted
    (-25000, -25000 - I.HOMING_TOL_COUNTS - 1),
])
def test_homing_that_drives_further_into_an_open_end_stop_faults(start, later):
    b = Bench()
    b.inputs = Inputs.on_end_stop(start)
    b.start()
    b.cycle(3)
    assert b.prog.state == State.HOMING
    b.inputs = Inputs.on_end_stop(later)
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP and b.outputs[-1][0] == 0


@pytest.mark.parametrize("position", [0, 5000, I.HOMING_ESCAPE_COUNTS - 1, -(I.HOMING_ESCAPE_COUNTS - 1)])
def test_an_open_end_stop_the_transducer_does_not_confirm_faults_homing_at_once(position):
    """An NC limit switch that reads open with the piston inside the stroke is a broken wire."""
    b = Bench()
    b.inputs = Inputs.on_end_stop(position)
    b.start()
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP and b.outputs[-1][0] == 0


def test_an_end_stop_that_opens_while_running_faults_even_far_out():
    b = Bench()
    b.set(run_samples=10**5)
    b.inputs = Inputs.on_end_stop(25000)
    b.start()
    b.inputs = Inputs(position=0)
    b.until(lambda p: p.state == State.RUNNING, 2000)
    b.inputs = Inputs.on_end_stop(25000)
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP


def test_end_stop_while_homing_faults():
    b = Bench()
    b.start()
    b.cycle(10)
    b.inputs = Inputs.on_end_stop(0)
    b.cycle()
    assert b.prog.state == State.FAULT and b.prog.fault == Fault.END_STOP and b.outputs[-1][0] == 0


def test_an_overrun_during_a_run_faults_it_and_in_idle_is_only_counted():
    b = Bench()
    b.inputs = Inputs(overruns=1)
    b.cycle(3)
    assert b.prog.state == State.IDLE and b.prog.status_block().overruns == 1
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 500)
    b.inputs = Inputs(overruns=2)
    b.cycle()
    assert b.prog.fault == Fault.OVERRUN and b.outputs[-1][:2] == (0, 0)


def test_the_trigger_is_stretched_over_the_first_10_running_cycles():
    b = Bench()
    b.set(run_samples=40)
    b.start()
    b.until(lambda p: p.state == State.DONE, 500)
    trig = [o[2] for o in b.outputs]
    first = trig.index(True)
    assert trig[first:first + I.TRIGGER_CYCLES] == [True] * I.TRIGGER_CYCLES and not any(trig[first + I.TRIGGER_CYCLES:])
    assert b.outputs[first][0] == TABLE[0] and b.outputs[first + 1][0] == TABLE[1]  # sample 0 with the trigger
    assert b.outputs[first - 1][2] is False and b.prog.state == State.DONE


# ---------------------------------------------------------------- the checksum engine (OB1) and its jobs
def test_homing_waits_for_the_checksum_engine():
    b = Bench(checksum_words_per_cycle=1)
    b.set(table_length=4)
    b.start()
    b.until(lambda p: p.state == State.RUNNING, 500)
    slow = Bench(checksum_words_per_cycle=1, homing_cycles=1)
    slow.start()
    n = slow.until(lambda p: p.state == State.RUNNING, 500)
    assert n == I.HOMING_CENTRED_CYCLES  # homing_cycles=1: the 50 centred cycles decide, not the 4-word sum


def test_stop_during_homing_abandons_the_checksum_pass_and_a_new_start_is_accepted():
    b = Bench(checksum_words_per_cycle=1)
    b.start()
    b.command(Command.STOP)
    b.cycle()
    assert b.prog.state == State.IDLE and not b.prog.busy
    seq = b.command(Command.START)  # the SCL used to refuse this (CsBusy) while the old pass ran on
    b.cycle()
    assert b.prog.command_ack == seq and b.prog.command_result == CommandResult.OK
    b.until(lambda p: p.state == State.RUNNING, 500)


def test_a_verify_acknowledges_with_the_checksums_once_the_engine_is_done():
    b = Bench(checksum_words_per_cycle=1)
    b.cycle(2)
    seq = b.command(Command.VERIFY)
    b.cycle()
    assert b.prog.status_block().flags & StatusFlags.VERIFY_BUSY and b.prog.command_ack != seq
    assert b.prog.state == State.IDLE
    start = b.command(Command.START)
    b.cycle()
    assert b.prog.command_ack == start and b.prog.command_result == CommandResult.BAD_STATE  # VERIFY busy
    b.until(lambda p: p.command_ack == seq, 10)
    st = b.prog.status_block()
    assert st.command_result == CommandResult.OK and not st.flags & StatusFlags.VERIFY_BUSY
    assert st.checksum1 == st.checksum2 == I.table_checksum(TABLE) and st.checksum_length == len(TABLE)


def test_warm_restart_during_verify_drops_it_without_an_acknowledgement():
    """OB100 clears the job: the first cycle after a restart must not acknowledge stale checksums."""
    b = Bench(checksum_words_per_cycle=1)
    b.cycle(2)
    b.set(table_length=4)
    seq = b.command(Command.VERIFY)
    b.cycle()
    assert b.prog.verify_busy
    b.prog.startup(b.ctrl, 0, b.inputs)  # CPU STOP -> RUN (or power) with the VERIFY half done
    b.tick = 0
    assert not b.prog.verify_busy and not b.prog.status_block().flags & StatusFlags.VERIFY_BUSY
    b.cycle(20)  # the engine finishes the old request meanwhile: nobody acknowledges it
    assert b.prog.command_ack != seq
    again = b.command(Command.VERIFY)
    b.until(lambda p: p.command_ack == again, 20)
    assert b.prog.command_result == CommandResult.OK


def test_warm_restart_while_homing_faults_cpu_restart_and_needs_a_new_heartbeat():
    b = Bench()
    b.start()
    b.prog.startup(b.ctrl, 0, b.inputs)
    st = b.prog.status_block()  # OB100 writes the status too
    assert st.state == State.FAULT and st.fault == Fault.CPU_RESTART and not st.flags & StatusFlags.HEARTBEAT_OK
    assert st.magic == I.PROGRAM_MAGIC and st.program_version == I.PROGRAM_VERSION


@pytest.mark.parametrize("positions", [[0] * 400, [400] * 60 + [100] * 400,
                                       [3000] * (I.HOMING_MAX_CYCLES + 500)])  # the last one times out
def test_chunked_homing_with_a_constant_position_plays_the_same_cycles(positions):
    """The emulator's fast path (cycles_available(n, inputs_constant=True)) against cycle by cycle."""
    run_end = [len(positions)] * len(positions)  # run_end[i]: the first j > i with another position
    for j in range(len(positions) - 2, -1, -1):
        run_end[j] = j + 1 if positions[j + 1] != positions[j] else run_end[j + 1]

    def run(chunked: bool):
        b = Bench()
        b.start()
        trace = []
        i = 0
        while b.prog.state == State.HOMING and i < len(positions):
            b.inputs = Inputs(position=positions[i])
            b.beat()  # a live host: only the homing decides here
            b.prog.begin_cycle(b.ctrl, b.tick, tables, b.inputs)
            if b.prog.state != State.HOMING:
                trace.append((0, b.prog.state))  # the cycle that ended the homing
                break
            k = b.prog.cycles_available(50, inputs_constant=True) if chunked else 1
            k = min(k, run_end[i] - i)  # the emulator chunks only while the position holds
            out = b.prog.homing_output if b.prog.state == State.HOMING else 0
            b.prog.end_cycles(k, out, 0, tables)
            trace += [(out, b.prog.state)] * k
            b.tick += k
            i += k
        return trace, b.prog.state, b.prog.fault
    fast, exact = run(True), run(False)
    assert fast == exact and fast[0][-1][1] != State.HOMING  # same cycles, and the homing did end
