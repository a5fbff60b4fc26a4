"""Emulated CPU 314 + rig + VIBXPERT, served over real S7 TCP by python-snap7's Server.

``EmulatedPlc`` behaves like the CPU running ``rig/plc/s7/ehes_rig.scl``:

- it negotiates a 240-byte PDU and refuses larger requests, like a CPU 314;
- a cycle thread executes the program (``program.PlcProgram``) once per 1 ms
  emulated cycle and plays the tables with zero-order hold on two SM332
  channels into the project's model (``RigStepper``), the hidden truth;
- it writes a VIBXPERT export per completed run (acceleration at 25.6 kHz,
  with sensor noise, t = 0 at sample 0 of the table);
- STOP mode (``set_cpu_mode`` or a client's ``plc_stop``) freezes the
  program and zeroes the outputs; ``kill``/``restart`` emulate a power cycle.

Time. ``time_scale`` is wall seconds per emulated second: 1 is real time, 2
half speed, 0.1 ten times faster, 0 as fast as possible. At 0 the thread
plays up to ``max_chunk`` cycles per step while homing, running or verifying
and otherwise waits for a control-DB write (idle cycles do nothing). Above 0,
with no write pending, it wakes once per ``WAKE_S`` and plays the cycles due
since then in one chunk; a write wakes it at once (docs/plc-interface.md). The
watchdog is measured on the wall clock, as on the CPU: the host's heartbeat
is a wall-clock signal, so fast emulated time must not trip it. The one
difference: a stall of the emulator's own process (a collector pass, a machine
without a free CPU) is not counted (rig.sim.stall): a CPU 314 never stalls.

Control writes are stamped with the emulated cycle that first reads them:
a write that arrives while a chunk is being computed is, in emulated time,
received after that chunk. The program reacts in the cycle that reads it,
so an e-stop zeroes the outputs in that very cycle (the budget is 2).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import queue
import re
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np
from snap7.datatypes import S7Area
from snap7.server import CPUState, Server
from snap7.type import SrvArea

from rig.errors import ConfigError, SimulationError
from rig.model import RigParams, RigStepper, load_params
from rig.model.params import canonical_name
from rig.plc import interface as I
from rig.plc.interface import Fault, State
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.writer import write_export
from rig.sim.program import RUN_ABORTED, RUN_DONE, RUN_STARTED, Control, Inputs, PlcProgram
from rig.sim.wiring import HEALTHY, Wiring
from rig.sim.stall import StallClock

if TYPE_CHECKING:
    from rig.sim.scl_program import SclProgram

log = logging.getLogger(__name__)

VIBXPERT_RATE_HZ = 25600.0
NOISE_RELATIVE = 0.005  # of the signal's standard deviation
NOISE_FLOOR = 0.003  # m/s²
# At a time scale > 0, with no control write pending, the cycle thread wakes this often (wall
# seconds) and plays the cycles that fell due meanwhile in one chunk (at most max_chunk).
WAKE_S = 0.01


# A process that runs only the emulator (`rig emulator`, the load bench's PLC) sets its
# interpreter's switch interval to this: the S7 server thread then waits at most ~1 ms for the
# cycle thread's interpreter lock per hand-over instead of Python's default 5 ms. With the
# default, a heartbeat's two round trips took up to 35 ms (p99 16 ms) in the load bench, where
# a CPU 314 answers in about a millisecond, and the heartbeat's gaps at the PLC were up to
# 70 ms longer than the rig process's own (which stayed within 100-114 ms).
S7_SWITCH_INTERVAL_S = 0.001

class Cpu314Server(Server):
    """python-snap7's pure-Python Server, made to answer like a CPU 314.

    The library negotiates up to 480 bytes, accepts any request size, has no
    SZL 0x0424 (operating mode; its client's ``get_cpu_state`` is a stub that
    always says RUN) and cannot drop its clients at once. This subclass
    patches exactly those points and leaves the protocol handling to the library.
    """

    def __init__(self, pdu_bytes: int = I.CPU_PDU_BYTES, on_control_write=None):
        super().__init__(log=False)
        self.pdu_bytes = int(pdu_bytes)
        self.on_control_write = on_control_write
        self.max_request_bytes = 0
        self.max_response_bytes = 0
        self.oversized_requests = 0
        self._sockets: set[socket.socket] = set()
        self._sock_lock = threading.Lock()

    # PDU negotiation: min(requested, 240) instead of min(requested, 480)
    def _handle_setup_communication(self, request):
        params = dict(request["parameters"])
        params["pdu_length"] = min(int(params.get("pdu_length", self.pdu_bytes)), self.pdu_bytes)
        return super()._handle_setup_communication({**request, "parameters": params})

    def _process_request(self, request_data, client_address):
        self.max_request_bytes = max(self.max_request_bytes, len(request_data))
        if len(request_data) > self.pdu_bytes:
            self.oversized_requests += 1
            log.warning("request of %d bytes exceeds the negotiated PDU of %d", len(request_data), self.pdu_bytes)
            try:
                return self._build_error_response(self._parse_request(request_data), 0x8500)
            except Exception:  # noqa: BLE001 - an unparsable oversized request gets no answer
                return None
        response = super()._process_request(request_data, client_address)
        if response:
            self.max_response_bytes = max(self.max_response_bytes, len(response))
        return response

    def _read_from_memory_area(self, area, db_number, start, count):
        data = self.memory_areas.get((area, db_number))
        if data is not None and (start < 0 or count < 0 or start + count > len(data)):
            return (0x05, bytearray())  # "address out of range", as a CPU answers it: no log line (clients probe sizes)
        return super()._read_from_memory_area(area, db_number, start, count)

    def _write_to_memory_area(self, area, db_number, start, write_data):
        if area == S7Area.DB and db_number == I.DB_CONTROL and self.on_control_write is not None:
            return self.on_control_write(lambda: super(Cpu314Server, self)._write_to_memory_area(
                area, db_number, start, write_data), start, bytes(write_data))
        return super()._write_to_memory_area(area, db_number, start, write_data)

    def _get_szl_data(self, szl_id, szl_index):
        if szl_id == 0x0424:  # operating mode: header LENTHDR=20, N_DR=1; record ereig, ae, bzu_id, ...
            mode = int(self.cpu_state) if self.cpu_state in (CPUState.RUN, CPUState.STOP) else 0
            record = bytes([0x43, 0x02 if mode == 8 else 0x01, 0xFF, mode]) + bytes(16)
            return bytes([0, 20, 0, 1]) + record
        data = super()._get_szl_data(szl_id, szl_index)
        if szl_id == 0x001C and data is not None:
            b = bytearray(data)
            b[6:30] = b"EHES rig (emulated)".ljust(24, b"\x00")
            b[40:64] = b"CPU 314".ljust(24, b"\x00")
            b[176:208] = b"CPU 314".ljust(32, b"\x00")
            return bytes(b)
        if szl_id == 0x0011:
            mlfb = b"6ES7 314-1AG14-0AB0".ljust(20, b"\x00")
            return bytes([0, 26, 0, 1]) + bytes([0, 1]) + mlfb + bytes([0, 3, 3, 0])
        if szl_id == 0x0131 and data is not None:
            return self.pdu_bytes.to_bytes(2, "big") + data[2:]
        if szl_id == 0x0000 and data is not None:
            return data + (0x0424).to_bytes(2, "big")
        return data

    def _handle_client(self, client_socket, address):
        with self._sock_lock:
            self._sockets.add(client_socket)
        try:
            super()._handle_client(client_socket, address)
        finally:
            with self._sock_lock:
                self._sockets.discard(client_socket)

    def drop_clients(self) -> None:
        """Cut every client connection now (power loss, cable pulled)."""
        with self._sock_lock:
            socks = list(self._sockets)
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


@dataclass(frozen=True)
class ControlWrite:
    """One host write into the control DB, stamped in emulated time."""

    cycle: int  # the first cycle whose control read sees it
    wall: float  # time.monotonic() at arrival
    start: int
    data: bytes


@dataclass(frozen=True)
class RunInfo:
    run_id: int
    valve_mask: int
    run_samples: int
    table: np.ndarray
    first_cycle: int
    export_path: Path | None


class EmulatedPlc:
    """The CPU 314 with its program, the rig model and the VIBXPERT, on one TCP port."""

    def __init__(
        self,
        port: int = 0,
        host: str = "127.0.0.1",
        *,
        export_dir: str | Path | None = None,
        effects: Mapping[str, float] | None = None,
        params: RigParams | None = None,
        time_scale: float = 0.0,
        seed: int = 0,
        homing_cycles: int = I.HOMING_MIN_CYCLES,
        checksum_words_per_cycle: int = I.EMULATED_CHECKSUM_WORDS_PER_CYCLE,
        tick_offset_ms: int = 0,
        tick_resolution_ms: int = I.TICK_RESOLUTION_MS,
        homing_physics: bool = False,
        limit_switch_m: float | None = None,
        wiring: Wiring = HEALTHY,
        substeps: int | None = None,  # None: RigStepper's 32, more where the effects are stiff
        max_chunk: int = 50,
        noise: bool = True,
        export_decimal: str = ",",
        trace_cycles: int = 200_000,
        program: str = "twin",
    ):
        if not math.isfinite(time_scale) or time_scale < 0:
            raise ConfigError(f"time scale {time_scale!r} must be 0 (as fast as possible) or a positive number")
        if max_chunk < 1:
            raise ConfigError("max_chunk must be at least 1")
        self.host = host
        self.port = int(port)
        self.time_scale = float(time_scale)
        # the rig's parameters (the config's by default), with the hidden effects on top of them
        base = params if params is not None else load_params()
        self.params = base.with_updates(**{canonical_name(k): v for k, v in effects.items()}) if effects else base
        if abs(self.params.plc_period - I.CYCLE_S) > 1e-12:
            raise ConfigError(f"plc_period = {self.params.plc_period:g} s, but the PLC's OB35 runs every {I.CYCLE_S:g} s")
        self.export_dir = Path(export_dir) if export_dir is not None else None
        if self.export_dir is not None:
            self.export_dir.mkdir(parents=True, exist_ok=True)
        self.seed = int(seed)
        self.noise = noise
        self.export_decimal = export_decimal
        self.max_chunk = int(max_chunk)
        self.stepper = RigStepper(self.params, substeps=substeps)
        self.stepper.advance([0], [0])  # load the compiled kernel now, not in the first run's first cycle
        self.stepper.reset()
        # the PLC program: the Python twin (chunks of cycles, the fast path) or the SCL source itself,
        # interpreted one cycle per step (rig/sim/scl_program.py)
        if program not in ("twin", "scl"):
            raise ConfigError(f"program {program!r} must be 'twin' or 'scl'")
        self.program_kind = program
        self.program: PlcProgram | SclProgram
        if program == "scl":
            if homing_cycles != I.HOMING_MIN_CYCLES:
                raise ConfigError(f"homing_cycles = {homing_cycles}: the SCL's HOMING_MIN is {I.HOMING_MIN_CYCLES}")
            from rig.sim.scl_program import SclProgram  # the SCL front end (lark) only when asked for

            self.program = SclProgram(checksum_words_per_cycle=checksum_words_per_cycle)
        else:
            self.program = PlcProgram(homing_cycles=homing_cycles, checksum_words_per_cycle=checksum_words_per_cycle)
        # SFC64 TIME_TCK: wall-clock ms modulo 2**31, restarting at 0 (+ the offset) after a warm restart
        self.tick_offset_ms = int(tick_offset_ms)
        self.tick_resolution_ms = max(1, int(tick_resolution_ms))
        self.clock = StallClock()  # TIME_TCK's clock (rig.sim.stall)
        self._tick_epoch = self.clock.now()
        # Homing. False: an ideal homing, the transducer reads the centre while homing and the model
        # is held (it is reset when the run starts anyway). True: the SCL's P controller drives the
        # model's valve 1 on the model's position, cycle by cycle (slow; see docs/plc-interface.md).
        self.homing_physics = bool(homing_physics)
        # The limit switches (I0.0/I0.1, NC): open while the piston is this far or further from the
        # centre, where the transducer reads it (runs; homing with homing_physics). Default 90 % of
        # half the stroke, inside the model's own end of stroke.
        self.limit_switch_m = 0.45 * self.params.stroke if limit_switch_m is None else float(limit_switch_m)
        if not 0 < self.limit_switch_m:
            raise ConfigError(f"limit_switch_m = {limit_switch_m!r} must be a positive distance from the centre")
        self.wiring = wiring  # installation faults (rig/sim/wiring.py), apart from the model's physics
        # what OB35 reads from the modules, and test hooks to make them lie
        self.position_override: int | None = None  # PIW260 as an INT (e.g. 0x7FFF overflow, -0x8000 wire break)
        self._end_stop_open = False  # the + limit switch (I0.0) forced open: the end_stop_open property
        self.end_stop_changed_cycle = 0  # the first cycle that read the last change of it
        self._chain_open = False  # the hardwired e-stop chain (I0.2) opened: the estop_chain_open property
        self.chain_changed_cycle = 0
        self.overruns = 0  # DB103.Overruns, as OB80 would count them (inject_overrun())
        self.diag_events = 0  # DB103.DiagEvents, as OB82 would count them (inject_diagnostic())
        self.signature_override: tuple[int, int] | None = None  # (version, magic): another program's DB102
        if wiring.program_version is not None:
            self.signature_override = (wiring.program_version, I.PROGRAM_MAGIC)
        self.program.run_id = self._first_run_id() - 1
        # the three DBs: retentive, they survive kill()/restart()
        self._ctrl = bytearray(I.CONTROL_SIZE)
        self._wave = bytearray(I.WAVEFORM_SIZE)
        self._stat = bytearray(I.STATUS_SIZE)
        self._stat[:] = I.encode_status(self.program.status_block())
        self._ctrl_lock = threading.Lock()
        # a chunk of cycles (``_step``) is begun and ended as one: a fault latched from outside
        # (``latch_fault``) lands between two chunks, never inside one whose outputs were already made
        self._step_lock = threading.Lock()
        self.stopped_seen = False  # set by the cycle thread when it is in STOP; tests clear it and wait
        self._ctrl_event = threading.Event()
        self._next_ctrl_cycle = 0
        self._writes: deque[ControlWrite] = deque(maxlen=1000)
        self._trace: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self._trace_len = 0
        self._trace_cap = int(trace_cycles)
        self._trace_lock = threading.Lock()
        self._run: RunInfo | None = None
        self.runs: list[RunInfo] = []
        self.server: Cpu314Server | None = None
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._cond = threading.Condition()
        self.error: BaseException | None = None
        self.late_cycles = 0
        self._vib_queue: queue.Queue = queue.Queue()
        self._vib_lock = threading.Lock()
        self._vib_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "EmulatedPlc":
        if self.server is not None:
            raise RuntimeError("emulator already started")
        self._make_server()
        self.clock.start()
        self._start_cycles()
        return self

    def stop(self) -> None:
        """Shut down for good (outputs 0)."""
        self._stop_cycles()
        self.clock.stop()
        self.flush_exports()
        if self.server is not None:
            self.server.drop_clients()
            self.server.stop()
            self.server = None

    def kill(self) -> None:
        """Power loss: every connection drops, the program stops, the outputs fall to 0."""
        self.stop()

    def restart(self) -> None:
        """Power back on, same port, same (retentive) DBs; the program starts with OB100."""
        if self.server is not None:
            raise RuntimeError("emulator is running; kill() it first")
        self._make_server()
        self.clock.start()
        self._start_cycles()

    def __enter__(self) -> "EmulatedPlc":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _make_server(self) -> None:
        srv = Cpu314Server(pdu_bytes=self.wiring.pdu_bytes, on_control_write=self._on_control_write)
        for db, buf in ((I.DB_CONTROL, self._ctrl), (I.DB_WAVEFORM, self._wave), (I.DB_STATUS, self._stat)):
            if db in self.wiring.db_sizes:  # another program's DB of that number, or none at all
                size = self.wiring.db_sizes[db]
                if size is not None:
                    srv.register_area(SrvArea.DB, db, bytearray(size))
                continue
            srv.register_area(SrvArea.DB, db, buf)
        srv.host = self.host
        srv.start(tcp_port=self.port)
        assert srv.server_socket is not None  # start() bound it or raised
        self.port = srv.server_socket.getsockname()[1]
        self.server = srv

    def _start_cycles(self) -> None:
        self._halt.clear()
        self._thread = threading.Thread(target=self._loop, name=f"plc-emulator:{self.port}", daemon=True)
        self._thread.start()

    def _stop_cycles(self) -> None:
        self._halt.set()
        self._ctrl_event.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        self._set_outputs_zero()

    # ------------------------------------------------------------------ test hooks
    def set_cpu_mode(self, mode: str) -> None:
        """'STOP' or 'RUN', as the mode switch (or a PG's STOP/hot start) would."""
        m = mode.upper()
        if m not in ("STOP", "RUN"):
            raise ValueError(f"CPU mode {mode!r} must be 'STOP' or 'RUN'")
        if self.server is None:
            raise RuntimeError("emulator is not running")
        self.server.cpu_state = CPUState.RUN if m == "RUN" else CPUState.STOP
        self._ctrl_event.set()

    def latch_fault(self, fault: Fault) -> None:
        """The program latches ``fault`` now, in whatever state it is, as if it had detected it
        (the watchdog with its flag); outputs 0. For faults the emulator cannot cause at will
        (homing timeout) or outside a run (a fault still latched when a sweep starts or resumes).

        It waits for the chunk of cycles in progress: before, a chunk begun before the latch ended
        after it, with its outputs live, while the status already said FAULT (a loaded test run
        saw a non-zero output in a cycle counted after the FAULT was visible)."""
        with self._step_lock:
            with self._ctrl_lock:
                events = self.program.raise_fault(Fault(fault))
                if fault == Fault.WATCHDOG:
                    self.program.watchdog_tripped = True
                self._write_status()
            self._handle_events(events)
        self._ctrl_event.set()

    @property
    def cpu_mode(self) -> str:
        if self.server is None:
            return "OFF"
        return "RUN" if self.server.cpu_state == CPUState.RUN else "STOP"

    def tick(self) -> int:
        """TIME_TCK now: ms since the last warm restart (+ tick_offset_ms), at its resolution, modulo 2**31."""
        ms = self.tick_offset_ms + int((self.clock.now() - self._tick_epoch) * 1000)
        return (ms - ms % self.tick_resolution_ms) % I.TICK_MODULUS_MS

    def position_counts(self) -> int:
        """The position as FB100 gets it: the SM331's reading of the model's piston, scaled by OB35
        (+-27648 = +-stroke/2), or the SM331's overflow/underflow code."""
        if self.position_override is not None:
            return int(self.position_override)
        if not self.homing_physics and self.program.state != State.RUNNING:
            return 0  # the ideal homing: outside a run the piston is taken to be where homing puts it
        return self._counts_of(float(self.stepper.state[0]))

    def _counts_of(self, x_m: float) -> int:
        x = x_m / (0.5 * self.params.stroke) * I.POSITION_FULL_SCALE_COUNTS
        if not math.isfinite(x) or x > 32511:  # beyond the SM331's overrange: overflow code
            return I.AI_OVERFLOW
        if x < -32512:
            return I.AI_UNDERFLOW
        return int(round(x))

    @property
    def end_stop_open(self) -> bool:
        return self._end_stop_open

    @end_stop_open.setter
    def end_stop_open(self, value: bool) -> None:
        """Open (True) or close a limit switch; stamped like a control write with the first cycle that reads it."""
        with self._ctrl_lock:
            self._end_stop_open = bool(value)
            self.end_stop_changed_cycle = self._next_ctrl_cycle
        self._ctrl_event.set()

    @property
    def estop_chain_open(self) -> bool:
        return self._chain_open

    @estop_chain_open.setter
    def estop_chain_open(self, value: bool) -> None:
        """Open (True: an e-stop button pressed) or close the hardwired e-stop chain (I0.2)."""
        with self._ctrl_lock:
            self._chain_open = bool(value)
            self.chain_changed_cycle = self._next_ctrl_cycle
        self._ctrl_event.set()

    @property
    def enable(self) -> bool:
        """Q4.2, the valve (and pump) enable output, after the last cycle played."""
        return self.program.enable

    def limit_switch_open(self) -> int:
        """The side (+1/-1) of a limit switch opened by the piston, 0 for none: only where the
        transducer reads the model's piston."""
        if self.position_override is not None or (not self.homing_physics and self.program.state != State.RUNNING):
            return 0
        x = float(self.stepper.state[0])
        return (1 if x > 0 else -1) if abs(x) >= self.limit_switch_m else 0

    def inputs(self) -> Inputs:
        side = self.limit_switch_open()
        return Inputs(self.position_counts(), end_stop1_ok=not (self._end_stop_open or side > 0),
                      end_stop2_ok=side >= 0, overruns=self.overruns,
                      chain_ok=not (self._chain_open and not self.wiring.chain_jumpered),
                      diag_events=self.diag_events)

    def inject_overrun(self) -> None:
        """What OB80 does when OB35 overruns its 1 ms (the emulator itself never overruns): the
        count wraps 32767 -> 0, as the SCL's OB80 counts."""
        self.overruns = 0 if self.overruns >= 32767 else self.overruns + 1
        self._ctrl_event.set()

    def inject_diagnostic(self) -> None:
        """What OB82 does on a diagnostic interrupt (an SM331 wire break): count, wrapping."""
        self.diag_events = 0 if self.diag_events >= 32767 else self.diag_events + 1
        self._ctrl_event.set()

    @property
    def trigger(self) -> bool:
        """Q4.0, the VIBXPERT trigger, after the last cycle played."""
        return self.program.trigger

    @property
    def outputs(self) -> tuple[int, int]:
        """Counts on the two SM332 channels now."""
        return self.program.out1, self.program.out2

    @property
    def cycle_count(self) -> int:
        return self.program.cycle_count

    def status(self) -> I.StatusBlock:
        return I.decode_status(bytes(self._stat))

    def control_writes(self) -> list[ControlWrite]:
        return list(self._writes)

    def output_trace(self, since_cycle: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cycle, out1, out2) for every recorded cycle >= since_cycle (the last ``trace_cycles``)."""
        with self._trace_lock:
            chunks = [c for c in self._trace if c[0] + len(c[1]) > since_cycle]
        if not chunks:
            return np.zeros(0, np.int64), np.zeros(0, np.int16), np.zeros(0, np.int16)
        cyc = np.concatenate([c0 + np.arange(len(u1)) for c0, u1, _ in chunks])
        u1 = np.concatenate([c[1] for c in chunks])
        u2 = np.concatenate([c[2] for c in chunks])
        keep = cyc >= since_cycle
        return cyc[keep], u1[keep], u2[keep]

    def wait_cycles(self, n: int, timeout: float = 10.0) -> int:
        """Block until ``n`` more cycles have run; returns the cycle count."""
        target = self.cycle_count + n
        with self._cond:
            if not self._cond.wait_for(lambda: self.cycle_count >= target or self.error is not None, timeout):
                raise TimeoutError(f"emulator did not run {n} cycles within {timeout} s")
        return self.cycle_count

    def export_path(self, run_id: int) -> Path:
        if self.export_dir is None:
            raise RuntimeError("emulator has no export folder")
        return self.export_dir / I.export_name(run_id)

    def wait_for_export(self, run_id: int, timeout: float = 10.0) -> Path:
        path = self.export_path(run_id)
        deadline = time.monotonic() + timeout
        while not path.exists():
            if time.monotonic() > deadline:
                raise TimeoutError(f"no export {path} within {timeout} s")
            time.sleep(0.005)
        return path

    @property
    def negotiated_pdu(self) -> int:
        return self.server.pdu_bytes if self.server else I.CPU_PDU_BYTES

    # ------------------------------------------------------------------ server side
    def _on_control_write(self, do_write, start: int, data: bytes) -> bool:
        with self._ctrl_lock:
            ok = do_write()
            if ok:
                self._writes.append(ControlWrite(self._next_ctrl_cycle, time.monotonic(), start, data))
        self._ctrl_event.set()
        return ok

    def _control(self) -> Control:
        ctrl = Control.decode(bytes(self._ctrl))
        if self.wiring.dead_heartbeat:
            ctrl = dataclasses.replace(ctrl, heartbeat=0)
        return ctrl

    def _read_tables(self, length: int) -> tuple[bytes, bytes]:
        n = 2 * max(0, min(length, I.WAVEFORM_SIZE // 4))
        return (bytes(self._wave[I.WAV_TABLE1:I.WAV_TABLE1 + n]), bytes(self._wave[I.WAV_TABLE2:I.WAV_TABLE2 + n]))

    # ------------------------------------------------------------------ the cycle thread
    def _loop(self) -> None:
        try:
            self._cycle_loop()
        except BaseException as err:  # noqa: BLE001 - any failure: outputs 0 and a visible fault
            log.exception("emulator cycle thread failed")
            self.error = err
            self.program.raise_fault(Fault.INTERNAL)
            self._write_status()
            with self._cond:
                self._cond.notify_all()

    def _cycle_loop(self) -> None:
        ts = I.CYCLE_S * self.time_scale
        was_running = False
        wall0, c0 = 0.0, 0
        while not self._halt.is_set():
            srv = self.server
            if srv is None or srv.cpu_state != CPUState.RUN:
                if was_running:
                    self._set_outputs_zero()  # SM332 output disable in STOP
                was_running = False
                self.stopped_seen = True  # the cycle thread itself is in STOP (the next RUN is a warm restart)
                self._ctrl_event.wait(0.002)
                self._ctrl_event.clear()
                continue
            if not was_running:  # OB100
                self._tick_epoch = self.clock.now()  # TIME_TCK restarts at 0
                with self._ctrl_lock:
                    events = self.program.startup(self._control(), self.tick(), self.inputs())
                self._handle_events(events)
                self._write_status()
                was_running = True
                wall0, c0 = time.monotonic(), self.program.cycle_count
            if ts > 0:
                now = time.monotonic()
                todo = c0 + int((now - wall0) / ts) - self.program.cycle_count
                # A write (or a test's injection) wakes the thread at once and is read by the first
                # cycle of the chunk then played; with none pending the thread wakes once per WAKE_S
                # and plays the cycles due since then in one chunk, so idle real time costs a wake
                # per WAKE_S, not one per cycle (docs/plc-interface.md, Latency).
                pending = self._ctrl_event.is_set()
                want = 1 if pending else max(1, min(self.max_chunk, int(WAKE_S / ts)))
                if todo < want:
                    delay = wall0 + (self.program.cycle_count + want - c0) * ts - now
                    if pending:
                        self._halt.wait(min(max(delay, 0.0), 0.002))
                    else:
                        self._ctrl_event.wait(min(max(delay, 0.0), WAKE_S))  # stop() sets it too
                    continue
                self._ctrl_event.clear()  # a write from now on wakes the next wait
                if todo > self.max_chunk:
                    self.late_cycles += todo - self.max_chunk
                n = min(todo, self.max_chunk)
            else:
                if self.program.busy:
                    n = self.max_chunk
                else:
                    self._ctrl_event.wait(0.002)
                    self._ctrl_event.clear()
                    if srv.cpu_state != CPUState.RUN or self._halt.is_set():
                        continue
                    n = 1
            self._step(n)
            if ts == 0:
                time.sleep(0)  # let the server threads answer between chunks

    def _step(self, n: int) -> None:
        with self._step_lock:
            k = self._step_chunk(n)
        while self.program_kind == "scl" and k < n and not self._halt.is_set():  # one cycle per step
            n -= k
            with self._step_lock:
                k = self._step_chunk(n)

    def _step_chunk(self, n: int) -> int:
        prog = self.program
        with self._ctrl_lock:
            ctrl = self._control()
            events = prog.begin_cycle(ctrl, self.tick(), self._read_tables, self.inputs())
            k = prog.cycles_available(n, inputs_constant=not self.homing_physics or self.position_override is not None)
            first = prog.cycle_count
            self._next_ctrl_cycle = first + k
        self._handle_events(events)
        u1 = u2 = None
        positions = None
        if prog.state == State.RUNNING:
            u1, u2 = prog.run_outputs(k)  # the PLC's own copy of the tables (DB104), LIMITed
            try:
                self.stepper.advance(*self._valves(u1, u2))
                fault = None
                if self.position_override is None and k > 1:  # what the transducer reads in the further cycles
                    positions = [self._counts_of(float(x)) for x in self.stepper.sample_end_x[:-1]]
            except SimulationError as err:
                log.warning("emulated rig: %s", err)
                fault = Fault.END_STOP
        elif prog.state == State.HOMING:
            u1 = np.full(k, prog.homing_output, np.int16)
            u2 = np.zeros(k, np.int16)
            fault = None
            if self.homing_physics and self.position_override is None:  # k == 1: the loop closes on the model
                try:
                    self.stepper.advance(*self._valves(u1, u2))
                except SimulationError as err:
                    log.warning("emulated rig while homing: %s", err)
                    fault = Fault.END_STOP
        else:
            u1 = u2 = np.zeros(k, np.int16)
            fault = None
        prog.end_cycles(k, u1[-1], u2[-1], self._read_tables, positions=positions, outputs=(u1, u2))
        if fault is not None:
            # the piston crossed the model's end of stroke inside this step, past the limit switches.
            # The model cannot go on from there, so the emulator puts it back at the centre.
            self._handle_events(prog.raise_fault(fault))
            self.stepper.reset()
        self._trace_add(first, u1, u2)
        self._write_status()
        with self._cond:
            self._cond.notify_all()
        if RUN_DONE in events:
            self._export_run()
        return k

    def _valves(self, u1: np.ndarray, u2: np.ndarray):
        """What the two valves get: the SM332's channels through the wiring, and nothing while the
        enable output (Q4.2) is off, unless the installation bypasses it."""
        v1, v2 = self.wiring.valves(u1, u2)
        if not self.program.enable and not self.wiring.enable_bypassed:
            return np.zeros_like(v1), np.zeros_like(v2)
        return v1, v2

    def _handle_events(self, events: list[str]) -> None:
        prog = self.program
        if RUN_STARTED in events:
            self.stepper.reset()  # homing centred the piston; t = 0 is sample 0 (the trigger)
            table = prog.run_outputs(prog.table_length)[0] if prog.valve_mask & 1 else prog.run_outputs(prog.table_length)[1]
            self._run = RunInfo(prog.run_id, prog.valve_mask, prog.run_samples, table, prog.cycle_count, None)
        if RUN_ABORTED in events:
            self._run = None

    def _set_outputs_zero(self) -> None:
        self.program.out1 = self.program.out2 = 0

    def _write_status(self) -> None:
        block = self.program.status_block()
        if self.signature_override is not None:
            version, magic = self.signature_override
            block = dataclasses.replace(block, program_version=int(version), magic=int(magic))
        raw = I.encode_status(block)
        srv = self.server
        lock = srv.area_locks.get((S7Area.DB, I.DB_STATUS)) if srv is not None else None
        if lock is None:
            self._stat[:] = raw
        else:
            with lock:
                self._stat[:] = raw

    def _trace_add(self, first: int, u1: np.ndarray, u2: np.ndarray) -> None:
        with self._trace_lock:
            self._trace.append((first, np.array(u1, np.int16), np.array(u2, np.int16)))
            self._trace_len += len(u1)
            while self._trace_len - len(self._trace[0][1]) >= self._trace_cap:
                self._trace_len -= len(self._trace.popleft()[1])

    # ------------------------------------------------------------------ the VIBXPERT
    def _first_run_id(self) -> int:
        """Continue after the highest run id in the export folder, so no export is overwritten."""
        if self.export_dir is None:
            return 1
        ids = [int(m.group(1)) for p in self.export_dir.glob("run_*.txt") if (m := re.fullmatch(r"run_(\d+)\.txt", p.name))]
        return max(ids, default=0) + 1

    def _export_run(self) -> None:
        """End of a run, in the cycle thread: note it and hand the export to the VIBXPERT thread.

        The VIBXPERT is a device of its own. Computing and writing its export
        (tens to hundreds of ms) in the PLC's cycle thread would make the
        emulated CPU miss its cycles; only a snapshot of the model's history
        is taken here."""
        run = self._run
        self._run = None
        if run is None:
            return
        path = self.export_path(run.run_id) if self.export_dir is not None else None
        if path is not None:
            snap = copy.copy(self.stepper)
            snap._v = list(self.stepper._v)  # reset() rebinds the list and advance() appends: the snapshot stays valid
            self._vib_queue.put((run, snap, path))
            self._ensure_vibxpert()
        self.runs.append(RunInfo(run.run_id, run.valve_mask, run.run_samples, run.table, run.first_cycle, path))

    def _ensure_vibxpert(self) -> None:
        with self._vib_lock:
            if self._vib_thread is None or not self._vib_thread.is_alive():
                self._vib_thread = threading.Thread(target=self._vibxpert, name="vibxpert-emulator", daemon=True)
                self._vib_thread.start()

    def _vibxpert(self) -> None:
        while True:
            try:
                item = self._vib_queue.get(timeout=1.0)
            except queue.Empty:
                with self._vib_lock:
                    if self._vib_queue.empty():
                        self._vib_thread = None
                        return
                continue
            try:
                self._write_export(*item)
            except Exception:  # noqa: BLE001 - a failed export is a missing file, as on the device
                log.exception("emulated VIBXPERT: export of run %s failed", item[0].run_id)
            finally:
                self._vib_queue.task_done()

    def flush_exports(self, timeout: float = 10.0) -> None:
        """Wait until the emulated VIBXPERT has written every export it was handed."""
        deadline = time.monotonic() + timeout
        while self._vib_queue.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.005)

    def _write_export(self, run: RunInfo, stepper, path: Path) -> None:
        duration = run.run_samples * I.CYCLE_S
        _, a = stepper.acceleration_record(VIBXPERT_RATE_HZ, duration)
        a = a * self.wiring.sensor_factor  # a sensor mounted the other way round, or a wrong sensitivity setting
        if self.noise:
            rng = np.random.default_rng([self.seed, run.run_id & 0x7FFFFFFF])
            sigma = NOISE_RELATIVE * float(np.std(a)) + NOISE_FLOOR
            a = a + rng.normal(0.0, sigma, a.size)
        now = datetime.now()
        meta = {
            "Device": "VIB 5.325;SN EMULATED",
            "Measurement point": "EHES/Rod/Axial",
            "Measurement ID": I.measurement_id(run.run_id),
            "Date": now.strftime("%d.%m.%Y"),
            "Time": now.strftime("%H:%M:%S"),
            "Sensor": "VIB 6.142R",
            "Sensitivity": "1.02;mV/(m/s²)",
            "Comment": describe_run(run.table, run.valve_mask, run.run_id),
        }
        rec = ExportRecord("acceleration", "m/s²", VIBXPERT_RATE_HZ, a, 0.0, meta)
        write_export(path, rec, decimal=self.export_decimal)


def describe_run(table: np.ndarray, valve_mask: int, run_id: int) -> str:
    """``f=… Hz c=… % valves=…`` when the table is one clean sine, else the run id."""
    t = np.asarray(table, dtype=np.float64)
    valves = {1: "single", 3: "dual"}.get(valve_mask)
    if t.size >= 4 and valves is not None:
        spec = np.fft.rfft(t)
        power = np.abs(spec[1:]) ** 2
        if power.size and power.sum() > 0:
            k = int(np.argmax(power)) + 1
            if power[k - 1] / (power.sum() + abs(spec[0]) ** 2) > 0.99:
                f = k / (t.size * I.CYCLE_S)
                c = 2 * abs(spec[k]) / t.size / I.MAX_COUNTS * 100
                return f"f={f:.6g} Hz c={round(c, 1):g} % valves={valves}"
    return f"run {I.measurement_id(run_id)}"
