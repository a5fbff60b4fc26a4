"""Helpers shared by the PLC tests (no fixtures file at tests/ level is ours to edit)."""

from __future__ import annotations

import contextlib
import dataclasses
import time

from rig.plc.client import PlcClient
from rig.plc import interface as I
from rig.plc.interface import Command
from rig.sim.emulator import EmulatedPlc
from rig.sim.program import Control


def wait_until(predicate, timeout: float = 5.0, interval: float = 0.002, what: str = "condition"):
    """Poll ``predicate`` until it returns a truthy value; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


HARNESS_ESTOP_BUDGET_S = 0.5


@contextlib.contextmanager
def rig_session(tmp_path=None, client: bool = True, **emu_kwargs):
    """An emulator on a free port of 127.0.0.1 and (optionally) a connected client."""
    emu = EmulatedPlc(export_dir=tmp_path, **emu_kwargs).start()
    cli = None
    try:
        if client:
            # the e-stop's socket budget of the test stack (tests/stack.py): the emulator shares this
            # interpreter, and on a busy box it can take longer than a CPU 314's 40 ms budget to answer
            cli = PlcClient(estop_budget=HARNESS_ESTOP_BUDGET_S).connect("127.0.0.1", emu.port)
            wait_until(lambda: cli.heartbeat_running, 2.0, what="first heartbeat")
        yield emu, cli
    finally:
        if cli is not None:
            cli.close()
        emu.stop()


# ---------------------------------------------------------------------------- making the PLC disagree
# Each hook below is a context manager that makes the emulated CPU misbehave in one precise way
# while it is active, so the client's checks can be shown to catch it (tests/integration/test_plc_upload_checks.py).


@contextlib.contextmanager
def corrupt_table_writes(emu: EmulatedPlc, table_start: int, sample: int, value: int):
    """S7 writes into the waveform DB land with ``sample`` of the table at ``table_start`` set to ``value``.

    A faulty writer, a bad CP, another host: the DB then holds something other than what was sent."""
    srv = emu.server
    if srv is None:
        raise RuntimeError("emulator is not running")
    orig = srv._write_to_memory_area
    offset = table_start + 2 * sample

    def corrupting(area, db, start, data):
        if db == I.DB_WAVEFORM and start <= offset < start + len(data):
            data = bytearray(data)
            data[offset - start:offset - start + 2] = int(value).to_bytes(2, "big", signed=True)
        return orig(area, db, start, data)

    srv._write_to_memory_area = corrupting  # type: ignore[method-assign]
    try:
        yield
    finally:
        srv._write_to_memory_area = orig  # type: ignore[method-assign]


@contextlib.contextmanager
def program_reads_tables(emu: EmulatedPlc, changes: dict[int, dict[int, int]]):
    """The PLC program sees table 1 and/or 2 with samples changed (``{table: {sample: value}}``).

    S7 reads of the DB still return what the host wrote: the program's view and the DB disagree
    (a memory fault, a wrong pointer in the SCL). Affects the VERIFY and homing checksums."""
    orig = emu._read_tables

    def reading(length: int) -> tuple[bytes, bytes]:
        out = [bytearray(t) for t in orig(length)]
        for table, samples in changes.items():
            for i, v in samples.items():
                if 2 * i + 2 <= len(out[table - 1]):
                    out[table - 1][2 * i:2 * i + 2] = int(v).to_bytes(2, "big", signed=True)
        return bytes(out[0]), bytes(out[1])

    emu._read_tables = reading  # type: ignore[method-assign]
    try:
        yield
    finally:
        del emu._read_tables  # back to the class's method


@contextlib.contextmanager
def program_reports(emu: EmulatedPlc, **fields):
    """The status DB the PLC publishes has ``fields`` (StatusBlock names) replaced."""
    prog = emu.program
    orig = prog.status_block

    def reporting() -> I.StatusBlock:
        return dataclasses.replace(orig(), **fields)

    prog.status_block = reporting  # type: ignore[method-assign]
    try:
        yield
    finally:
        del prog.status_block


@contextlib.contextmanager
def program_receives(emu: EmulatedPlc, on: Command, /, *, before=None, clock_offset: float = 0.0, times: int = 1,
                     inputs: dict | None = None, **fields):
    """In the cycle that executes the next new ``on`` command, the program reads the control DB with
    ``fields`` (``Control`` names) replaced and its clock ``clock_offset`` s ahead; ``before(program)``
    runs just before that cycle (e.g. a limit switch trips); ``inputs`` (``Inputs`` names) replace what
    OB35 reads from the modules in that cycle (e.g. the e-stop chain opens). For the first ``times`` such commands
only (default once); later cycles are untouched."""
    prog = emu.program
    orig = prog.begin_cycle
    last_seq = Control.decode(bytes(emu._ctrl)).command_seq
    fired: list[int] = []

    def cycle(ctrl: Control, tick: int, tables, *rest):
        nonlocal last_seq
        new = ctrl.command_seq != last_seq
        last_seq = ctrl.command_seq
        if new and len(fired) < times and ctrl.command & on:
            fired.append(ctrl.command_seq)
            if before is not None:
                before(prog)
            changes = dict(fields)
            if clock_offset:
                changes.setdefault("heartbeat", prog.heartbeat_seen)  # no beat seen in this cycle either
            ahead = (int(tick) + round(clock_offset * 1000)) % 2**31  # TIME_TCK in ms, wrapping
            if inputs:
                rest = (dataclasses.replace(rest[0] if rest else emu.inputs(), **inputs), *rest[1:])
            return orig(dataclasses.replace(ctrl, **changes), ahead, tables, *rest)
        return orig(ctrl, tick, tables, *rest)

    prog.begin_cycle = cycle  # type: ignore[method-assign,assignment]
    try:
        yield fired
    finally:
        del prog.begin_cycle
