"""The S7-300 client: upload, verify, run, watch, stop (python-snap7 3.x).

Safety rules this client keeps (docs/plc-interface.md, "Host side"):

- Two S7 connections: ``main`` for tables, commands and status, ``safety``
  for the heartbeat and the e-stop. A slow upload never delays an e-stop.
- The heartbeat is written every 100 ms by a supervisor thread. It stops
  whenever the client is in doubt (link lost, e-stop not deliverable,
  ``stop_heartbeat()``), so the PLC's watchdog zeroes the outputs within
  500 ms even if nothing else gets through.
- Reconnect is done by the supervisor with exponential backoff. A call made
  while the link is down fails at once with ``PlcConnectionError``. If a run
  was in flight when the link broke, the first thing written after the
  reconnect is the e-stop: a run the host lost sight of is never resumed.
- ``outputs_zero(reason)`` is the one safety path (used on timeouts and
  unexpected errors); it never raises.
- Nothing is written to a PLC before it is identified (``rig.plc.identify``):
  the DB sizes and the program signature are read at every (re)connect, the
  signature again before every heartbeat and every command. On a mismatch
  the client writes nothing, drops the link with the reason
  (``program_problem``) and keeps checking, reading only.
- An e-stop and every fault a person must look at are cleared only by a person's
  ``reset()``. ``recover_reset()`` (the runner's recovery after a failed point) clears only
  what ``rig.plc.holds`` allows it: an e-stop this client wrote itself on its safety path, and
  ``interface.HOST_CLEARABLE_FAULTS``; ``hold()`` says what keeps a run from starting.

The library's own auto-reconnect and heartbeat are not used: they retry
inside the caller's call (sleeping up to 30 s) and would resume silently.
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from dataclasses import dataclass
from collections import deque
from collections.abc import Callable

import numpy as np
import snap7
from snap7.error import S7ConnectionError, S7Error, S7TimeoutError

from rig.errors import TableError
from rig.model.table import MAX_TABLE_SAMPLES, volts_to_counts
from rig.plc import identify
from rig.plc.holds import PERSON_RESET, Hold, hold_of
from rig.plc import interface as I
from rig.plc.errors import (
    PlcCommandRejected,
    PlcConnectionError,
    PlcError,
    PlcFault,
    PlcProgramMismatch,
    PlcProtocolError,
    PlcResetRequired,
    PlcRunAborted,
    PlcStateError,
    PlcStopMode,
    PlcTimeout,
    PlcValueError,
    PlcVerifyError,
)
from rig.plc.interface import Command, CommandResult, CpuMode, State, StatusBlock, StatusFlags

HEARTBEAT_TRACE_ENV = "RIG_HEARTBEAT_TRACE"
log = logging.getLogger(__name__)

# Budget of the library's own chunking (client_base.py: PDU - 35 for writes,
# PDU - 18 for reads). Chunks are cut to whole INTs inside that budget, so the
# library never splits them again and no INT straddles two requests.
WRITE_OVERHEAD = 35
READ_OVERHEAD = 18

_LINK_ERRORS = (S7ConnectionError, S7TimeoutError, OSError, ConnectionError)


@dataclass(frozen=True)
class UploadResult:
    length: int
    checksum: int
    write_requests: int  # S7 write requests the upload took (both tables)


def _valve_mask(valves) -> int:
    names = {"single": 1, "valve1": 1, "valve2": 2, "dual": 3, "both": 3}
    if isinstance(valves, str):
        if valves.lower() not in names:
            raise PlcValueError(f"valve selection {valves!r} must be one of {', '.join(names)} or a mask 1, 2, 3")
        return names[valves.lower()]
    try:
        m = int(valves)
    except (TypeError, ValueError):
        raise PlcValueError(f"valve mask {valves!r} must be 1 (valve 1), 2 (valve 2) or 3 (both)") from None
    if m not in (1, 2, 3) or m != valves:
        raise PlcValueError(f"valve mask {valves!r} must be 1 (valve 1), 2 (valve 2) or 3 (both)")
    return m


def validate_counts(counts) -> np.ndarray:
    """The table as int16, or PlcValueError naming what is wrong."""
    arr = np.asarray(counts)
    if arr.ndim != 1:
        raise PlcValueError(f"a waveform table is one-dimensional; got shape {arr.shape}")
    if not 1 <= arr.size <= MAX_TABLE_SAMPLES:
        raise PlcValueError(f"a waveform table holds 1..{MAX_TABLE_SAMPLES} samples; got {arr.size}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise PlcValueError("table counts must be whole numbers; convert volts with upload_volts()")
    worst = int(np.max(np.abs(arr.astype(np.int64))))
    if worst > I.MAX_COUNTS:
        i = int(np.argmax(np.abs(arr.astype(np.int64))))
        raise PlcValueError(
            f"table sample {i} = {int(arr[i])} counts is beyond the SM332 range ±{I.MAX_COUNTS} (±10 V)"
        )
    return arr.astype(np.int16)


class _Link:
    """One snap7 connection with its lock."""

    def __init__(self, name: str):
        self.name = name
        self.cli: snap7.Client | None = None
        self.lock = threading.Lock()

    def open(self, host: str, port: int, rack: int, slot: int, timeout: float) -> None:
        cli = snap7.Client()
        cli.connect(host, rack, slot, port)
        if cli.connection is not None and cli.connection.socket is not None:
            # the library's RecvTimeout parameter is not applied to the socket in 3.3
            cli.connection.timeout = timeout
            cli.connection.socket.settimeout(timeout)
        self.cli = cli

    def close(self) -> None:
        cli, self.cli = self.cli, None
        if cli is not None:
            try:
                cli.disconnect()
            except Exception:  # noqa: BLE001 - closing a broken link must not raise
                pass


class PlcClient:
    """Client of the EHES rig PLC program (docs/plc-interface.md)."""

    def __init__(
        self,
        *,
        io_timeout: float = 1.0,
        command_timeout: float = 2.0,
        heartbeat_period: float = I.HEARTBEAT_PERIOD_S,
        reconnect_initial: float = 0.1,
        reconnect_max: float = 2.0,
        poll_interval: float = 0.005,
        estop_budget: float = 0.040,
    ):
        self.io_timeout = io_timeout
        self.command_timeout = command_timeout
        self.heartbeat_period = heartbeat_period
        self.reconnect_initial = reconnect_initial
        self.reconnect_max = reconnect_max
        self.poll_interval = poll_interval
        self.estop_budget = estop_budget
        self.host = ""
        self.port = I.DEFAULT_PORT
        self.rack = I.RACK
        self.slot = I.SLOT
        self._main = _Link("main")
        self._safety = _Link("safety")
        self._cmd_lock = threading.RLock()
        self._up = False
        self._closed = True
        self._down_reason = "not connected"
        self._wake = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._hb_enabled = True  # stop_heartbeat()/resume_heartbeat()
        self._doubt = False  # an e-stop could not be delivered: no heartbeat until it is
        self._hb_value = 0
        self._hb_last_ok = 0.0
        self.heartbeats_sent = 0
        # RIG_HEARTBEAT_TRACE=PATH (the load bench): each delivered beat's start and end
        # (time.monotonic), kept in memory and written to PATH.<pid> on close(), to tell where a
        # late beat waited: here (before the beat went out) or at the PLC (after)
        self._beat_trace = os.environ.get(HEARTBEAT_TRACE_ENV)
        self.beat_times: deque[tuple[float, float]] | None = deque(maxlen=100_000) if self._beat_trace else None
        self.reconnects = 0
        self._verified: tuple[int, int] | None = None  # (checksum, length)
        self._run_in_flight: int | None = None
        self.last_safety_reason: str | None = None
        # Who wrote the e-stop (rig.plc.holds): the reason of this client's own (outputs_zero, the
        # supervisor's after a broken link) and whether a person's came since the last reset().
        self._own_estop: str | None = None
        self._person_estop = False
        self._person_estops = 0  # counts every person's e-stop: recover_reset() notices one that crosses it
        self._pdu = I.CPU_PDU_BYTES
        self._program_problem: str | None = None  # why the PLC is not (or no longer) taken for the rig's
        self.liveness_timeout = 2.0  # s to wait for DB102's cycle counter to move at identification (a bound, not a speed)
        # The runner's lease (rig.sweep.lease): no beat while it answers False, so a hung runner
        # lets the watchdog zero the outputs. ``on_poll`` is called from every status-polling wait,
        # so the waiting thread can show it is alive.
        self.beat_gate: Callable[[], bool] | None = None
        self.on_poll: Callable[[], None] | None = None

    # ------------------------------------------------------------------ connection
    def connect(self, host: str, port: int = I.DEFAULT_PORT, rack: int = I.RACK, slot: int = I.SLOT) -> "PlcClient":
        if not self._closed:
            raise PlcStateError(f"already connected to {self.host}:{self.port}; close() first")
        self.host, self.port, self.rack, self.slot = host, int(port), int(rack), int(slot)
        try:
            self._open_links()
            self._identify()  # reads only; nothing is written before it passes
        except PlcConnectionError:
            self._close_links()
            raise
        self._closed = False
        self._up = True
        self._hb_enabled = True
        self._doubt = False
        # The first beat now, not a period later: a run may start as soon as connect() returns.
        self._beat()
        self._supervisor = threading.Thread(target=self._supervise, name=f"plc-heartbeat:{host}:{port}", daemon=True)
        self._supervisor.start()
        return self

    def close(self) -> None:
        """Stop the heartbeat and disconnect (a run in flight is then stopped by the watchdog)."""
        self._closed = True
        self._wake.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=5)
            self._supervisor = None
        self._close_links()
        self._up = False
        self._down_reason = "closed"
        if self.beat_times is not None and self._beat_trace:
            try:
                with open(f"{self._beat_trace}.{os.getpid()}", "w") as f:
                    f.write("\n".join(f"{a:.6f} {b:.6f}" for a, b in self.beat_times))
            except OSError as err:
                log.warning("heartbeat trace not written: %s", err)

    def __enter__(self) -> "PlcClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._up and not self._closed

    @property
    def down_reason(self) -> str:
        """Why the link is (or was last) down."""
        return self._down_reason

    @property
    def program_problem(self) -> str | None:
        """Why the PLC at the address does not run this program (None: identified, or not checked yet)."""
        return self._program_problem

    @property
    def pdu_length(self) -> int:
        return self._pdu

    @property
    def heartbeat_running(self) -> bool:
        return self.connected and self._hb_enabled and not self._doubt and (time.monotonic() - self._hb_last_ok) < 3 * self.heartbeat_period

    def wait_connected(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not self.connected:
            if self._closed:
                raise PlcStateError("client is closed")
            if time.monotonic() > deadline:
                raise PlcConnectionError(f"PLC at {self.host}:{self.port} not reachable within {timeout} s: {self._down_reason}")
            hook = self.on_poll
            if hook is not None:
                hook()
            time.sleep(0.01)

    def _open_links(self) -> None:
        try:
            for link in (self._main, self._safety):
                link.open(self.host, self.port, self.rack, self.slot, self.io_timeout)
        except Exception as err:  # noqa: BLE001 - every connect failure is a connection error
            raise PlcConnectionError(
                f"cannot connect to the PLC at {self.host}:{self.port} (rack {self.rack}, slot {self.slot}): {err}"
            ) from err
        main, safety = self._main.cli, self._safety.cli
        assert main is not None and safety is not None  # open() set both or raised
        self._pdu = min(main.pdu_length, safety.pdu_length)
        if self._pdu < 64:
            raise PlcConnectionError(f"PLC negotiated an unusable PDU of {self._pdu} bytes")

    def _close_links(self) -> None:
        self._main.close()
        self._safety.close()

    def _identify(self) -> None:
        """DB sizes, the program signature and a running cycle counter, read on the main link.

        PlcProgramMismatch if any differs: nothing is written to a PLC that has not passed all three."""
        with self._main.lock:
            try:
                problem = identify.program_problem(self._main.cli)
                if problem is None:  # sizes and signature can be copied; a cycling OB35 cannot
                    problem = identify.running_problem(self._main.cli, self.liveness_timeout)
            except identify.LINK_ERRORS as err:
                raise PlcConnectionError(f"cannot identify the program of the PLC at {self.host}:{self.port}: {err}") from err
        self._program_problem = problem
        if problem is not None:
            msg = (f"the PLC at {self.host}:{self.port} does not run the EHES rig program: {problem}; "
                   "nothing was written to it")
            log.error(msg)
            raise PlcProgramMismatch(msg, problem)

    def _program_changed(self, problem: str, where: str) -> PlcProgramMismatch:
        """The signature went wrong on a live link: stop writing, drop the link, re-identify (reading only)."""
        self._program_problem = problem
        msg = (f"{where}: the PLC at {self.host}:{self.port} no longer runs the EHES rig program: {problem}; "
               "nothing more is written to it")
        log.error(msg)
        self._up = False
        self._down_reason = msg
        self._wake.set()
        return PlcProgramMismatch(msg, problem)

    def _require_program(self, where: str) -> None:
        """Read the signature (main link) before a command writes anything."""
        problem = self._io(self._main, f"{where}: program signature read", identify.signature_problem_of)
        if problem is not None:
            raise self._program_changed(problem, where)

    def _link_lost(self, err: BaseException, where: str) -> None:
        if self._up:
            log.warning("PLC link lost during %s: %s", where, err)
        self._up = False
        self._down_reason = f"{where}: {err}"
        self._wake.set()

    def _io(self, link: _Link, where: str, fn, lock_timeout: float | None = None):
        """Run ``fn(snap7_client)`` under the link's lock; map every failure to a PlcError."""
        if self._closed:
            raise PlcStateError("client is closed; connect() first")
        if not self._up:
            if self._program_problem is not None:
                raise PlcProgramMismatch(f"{where}: refused, nothing written: {self._down_reason}", self._program_problem)
            raise PlcConnectionError(
                f"{where}: no link to the PLC at {self.host}:{self.port} ({self._down_reason}); reconnecting"
            )
        acquired = link.lock.acquire(timeout=-1 if lock_timeout is None else lock_timeout)
        if not acquired:
            raise PlcTimeout(f"{where}: the {link.name} connection is busy")
        try:
            if link.cli is None:
                raise PlcConnectionError(f"{where}: no link to the PLC at {self.host}:{self.port}; reconnecting")
            return fn(link.cli)
        except PlcError:
            raise
        except _LINK_ERRORS as err:
            self._link_lost(err, where)
            raise PlcConnectionError(f"{where}: link to the PLC at {self.host}:{self.port} failed: {err}") from err
        except (S7Error, RuntimeError, ValueError) as err:
            raise PlcProtocolError(f"{where}: the PLC refused or sent an unexpected answer: {err}") from err
        finally:
            link.lock.release()

    # ------------------------------------------------------------------ supervisor: heartbeat + reconnect
    def _supervise(self) -> None:
        _raise_thread_priority()
        next_beat = time.monotonic()
        delay = self.reconnect_initial
        while not self._closed:
            if self._up:
                delay = self.reconnect_initial
                now = time.monotonic()
                if now >= next_beat:
                    next_beat = max(next_beat + self.heartbeat_period, now)
                    if self._doubt:
                        self._deliver_pending_estop()
                    if self._hb_enabled and not self._doubt and self._gate_open():
                        self._beat()
                self._wake.wait(max(0.0, next_beat - time.monotonic()))
                self._wake.clear()
                continue
            # link down: a run in flight is lost; try to zero it on whatever still works, then reconnect
            if self._run_in_flight is not None and self._safety.cli is not None and self._program_problem is None:
                if self._safety.lock.acquire(timeout=0.005):
                    try:
                        self._write_fast(self._safety.cli, I.DB_CONTROL, I.CTL_ESTOP, bytearray(struct.pack(">h", 1)))
                        self._own_estop = self._own_estop or f"the link broke while run {self._run_in_flight} was in flight"
                        log.warning("run %s e-stopped over the safety connection after the link broke", self._run_in_flight)
                    except Exception:  # noqa: BLE001 - best effort; the watchdog is the backstop
                        pass
                    finally:
                        self._safety.lock.release()
            self._close_links()
            if self._closed:
                break
            try:
                self._open_links()
                self._identify()  # reads only, again after every reconnect
            except PlcConnectionError as err:
                self._close_links()
                self._down_reason = str(err)
                self._wake.wait(delay)
                self._wake.clear()
                delay = min(delay * 2, self.reconnect_max)
                continue
            self.reconnects += 1
            if self._run_in_flight is not None or self._doubt:
                # The pending e-stop goes out before any command sees the link up: a reset() waiting
                # for the reconnect (a sweep recovering from a failed point) must come after it, or
                # the late e-stop would land on the freshly reset PLC and refuse the next run.
                held = self._cmd_lock.acquire(timeout=self.command_timeout + 1.0)  # never wait forever to e-stop
                try:
                    self._up = True
                    what = f"run {self._run_in_flight} was in flight" if self._run_in_flight is not None else "an e-stop was pending"
                    if self.outputs_zero(f"reconnected while {what}"):
                        self._run_in_flight = None
                finally:
                    if held:
                        self._cmd_lock.release()
            else:
                self._up = True
            log.info("reconnected to the PLC at %s:%s", self.host, self.port)
            next_beat = time.monotonic()

    def _gate_open(self) -> bool:
        gate = self.beat_gate
        if gate is None:
            return True
        try:
            return bool(gate())
        except Exception:  # noqa: BLE001 - a broken lease means no proof of life: no beat
            log.exception("the heartbeat's lease check failed; no beat")
            return False

    def _beat(self) -> None:
        value = self._hb_value % 32767 + 1
        data = bytearray(struct.pack(">h", value))

        def beat(c):
            problem = identify.signature_problem_of(c)  # the program is still ours: then, and only then, write
            if problem is None:
                c.db_write(I.DB_CONTROL, I.CTL_HEARTBEAT, data)
            return problem

        started = time.monotonic()
        try:
            problem = self._io(self._safety, "heartbeat", beat)
        except PlcError as err:
            log.warning("heartbeat not delivered: %s", err)
            return
        if problem is not None:
            self._program_changed(problem, "heartbeat")
            return
        self._hb_value = value
        self._hb_last_ok = time.monotonic()
        self.heartbeats_sent += 1
        if self.beat_times is not None:
            self.beat_times.append((started, self._hb_last_ok))

    def stop_heartbeat(self) -> None:
        """Stop beating on purpose: the PLC's watchdog then zeroes the outputs within 500 ms."""
        self._hb_enabled = False

    def resume_heartbeat(self) -> None:
        self._hb_enabled = True
        self._wake.set()

    # ------------------------------------------------------------------ reading
    def status(self) -> StatusBlock:
        raw = self._io(self._main, "status read", lambda c: c.db_read(I.DB_STATUS, 0, I.STATUS_SIZE))
        try:
            st = I.decode_status(bytes(raw))
        except ValueError as err:
            raise PlcProtocolError(f"status DB {I.DB_STATUS}: {err}") from err
        problem = identify.signature_problem(struct.pack(">hI", st.program_version, st.magic))
        if problem is not None:
            raise self._program_changed(problem, "status read")
        return st

    def cpu_mode(self) -> CpuMode:
        """RUN/STOP from SZL 0x0424 (the status DB cannot say STOP: the program is not running then)."""
        return identify.mode_of(self._io(self._main, "CPU mode read (SZL 0x0424)", identify.read_mode_byte))

    def _read_chunked(self, db: int, start: int, size: int) -> bytes:
        step = (self._pdu - READ_OVERHEAD) // 2 * 2
        out = bytearray()
        for off in range(0, size, step):
            n = min(step, size - off)
            out += self._io(self._main, f"read DB{db}.{start + off}", lambda c: c.db_read(db, start + off, n))
        return bytes(out)

    def _write_chunked(self, db: int, start: int, data: bytes) -> int:
        step = (self._pdu - WRITE_OVERHEAD) // 2 * 2
        count = 0
        for off in range(0, len(data), step):
            chunk = bytearray(data[off:off + step])
            self._io(self._main, f"write DB{db}.{start + off}", lambda c: c.db_write(db, start + off, chunk))
            count += 1
        return count

    # ------------------------------------------------------------------ commands
    def _wait_status(self, what: str, done, timeout: float) -> StatusBlock:
        """Poll the status DB until ``done(status)``; STOP mode and silence become clear errors."""
        deadline = time.monotonic() + timeout
        last_cycle, last_change = None, time.monotonic()
        while True:
            st = self.status()
            if done(st):
                return st
            now = time.monotonic()
            if st.cycle_count != last_cycle:
                last_cycle, last_change = st.cycle_count, now
            elif now - last_change > 0.1 and self.cpu_mode() != CpuMode.RUN:
                raise PlcStopMode(f"{what}: the PLC CPU is in STOP mode; put it in RUN first")
            if now > deadline:
                if self.cpu_mode() != CpuMode.RUN:
                    raise PlcStopMode(f"{what}: the PLC CPU is in STOP mode; put it in RUN first")
                raise PlcTimeout(f"{what}: no answer from the PLC program within {timeout:g} s")
            hook = self.on_poll
            if hook is not None:
                hook()
            time.sleep(self.poll_interval)

    def _command(self, bits: Command, timeout: float | None = None) -> StatusBlock:
        with self._cmd_lock:
            self._require_program(f"{bits.name} command")
            raw = self._io(self._main, "command sequence read", lambda c: c.db_read(I.DB_CONTROL, I.CTL_COMMAND_SEQ, 2))
            seq = I.next_seq(struct.unpack(">h", bytes(raw))[0])
            word = bytearray(struct.pack(">h", int(bits)))
            self._io(self._main, f"{bits.name} command", lambda c: c.db_write(I.DB_CONTROL, I.CTL_COMMAND, word))
            seqb = bytearray(struct.pack(">h", seq))
            self._io(self._main, f"{bits.name} command", lambda c: c.db_write(I.DB_CONTROL, I.CTL_COMMAND_SEQ, seqb))
            st = self._wait_status(f"{bits.name} command", lambda s: s.command_ack == seq,
                                   self.command_timeout if timeout is None else timeout)
        if st.command_result != CommandResult.OK:
            res = st.command_result
            text = I.RESULT_TEXT.get(res, f"code {res}")
            name = getattr(res, "name", str(res))
            raise PlcCommandRejected(f"PLC rejected {bits.name}: {name} ({text}); state {st.state.name}", res)
        return st

    def upload_volts(self, volts) -> UploadResult:
        """Convert with the spec's rounding (rig.model.table.volts_to_counts) and upload.

        Within ±10 V values are rounded and clipped to ±27648; beyond ±10 V the
        request is rejected."""
        try:
            counts = volts_to_counts(volts)
        except TableError as err:
            raise PlcValueError(str(err)) from err
        return self.upload_tables(counts)

    def upload_tables(self, counts) -> UploadResult:
        """Write the table to both valves' tables, read back and verify; raise unless identical.

        Both tables always get the same table: a single run simply masks
        valve 2. Nothing can start until this has succeeded."""
        arr = validate_counts(counts)
        self._verified = None
        st = self.status()
        if st.state in (State.HOMING, State.RUNNING):
            raise PlcStateError(f"cannot upload while the PLC is {st.state.name}; stop the run first")
        raw = arr.astype(">i2").tobytes()
        checksum = I.table_checksum(arr)
        requests = self._write_chunked(I.DB_WAVEFORM, I.WAV_TABLE1, raw)
        requests += self._write_chunked(I.DB_WAVEFORM, I.WAV_TABLE2, raw)
        params = bytearray(struct.pack(">h", arr.size))
        self._io(self._main, "table length write", lambda c: c.db_write(I.DB_CONTROL, I.CTL_TABLE_LENGTH, params))
        exp = bytearray(struct.pack(">I", checksum))
        self._io(self._main, "checksum write", lambda c: c.db_write(I.DB_CONTROL, I.CTL_EXPECTED_CHECKSUM, exp))
        for name, start in (("table 1", I.WAV_TABLE1), ("table 2", I.WAV_TABLE2)):
            back = np.frombuffer(self._read_chunked(I.DB_WAVEFORM, start, len(raw)), ">i2")
            bad = np.flatnonzero(back != arr)
            if bad.size:
                i = int(bad[0])
                raise PlcVerifyError(
                    f"read-back of {name} differs from what was sent at {bad.size} samples, first at sample {i}: "
                    f"sent {int(arr[i])}, the PLC holds {int(back[i])}; nothing will start"
                )
        st = self._command(Command.VERIFY)
        problems = []
        if st.checksum_length != arr.size:
            problems.append(f"the PLC summed {st.checksum_length} samples, not {arr.size}")
        for name, cs in (("table 1", st.checksum1), ("table 2", st.checksum2)):
            if cs != checksum:
                problems.append(f"{name} checksum is {cs:#010x} on the PLC, {checksum:#010x} sent")
        if st.checksum1 != st.checksum2:
            problems.append("the two valves' tables differ")
        if problems:
            raise PlcVerifyError("table verification failed: " + "; ".join(problems) + "; nothing will start")
        self._verified = (checksum, int(arr.size))
        return UploadResult(int(arr.size), checksum, requests)

    def start_run(self, valve_mask, n_samples: int) -> int:
        """Start a run of ``n_samples`` samples on the valves in ``valve_mask``; return its run id."""
        mask = _valve_mask(valve_mask)
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)):
            raise PlcValueError(f"run length {n_samples!r} must be a whole number of samples")
        if not 1 <= int(n_samples) <= 2**31 - 1:
            raise PlcValueError(f"run length {n_samples} must be 1..{2**31 - 1} samples")
        if self._verified is None:
            raise PlcStateError("no verified table upload; call upload_tables() first")
        if self.cpu_mode() != CpuMode.RUN:
            raise PlcStopMode("cannot start a run: the PLC CPU is in STOP mode; put it in RUN first")
        st = self.status()
        if st.state == State.FAULT:
            raise PlcFault(f"cannot start a run: the PLC is in fault ({_fault_text(st)}); reset() first", st)
        if st.state not in (State.IDLE, State.DONE):
            raise PlcStateError(f"cannot start a run while the PLC is {st.state.name}")
        if not self.heartbeat_running and not self._heartbeat_resumes(time.monotonic() + self.start_heartbeat_wait_s):
            raise PlcStateError("cannot start a run: the heartbeat is not running")
        checksum, length = self._verified
        params = bytearray(struct.pack(">hhiI", mask, length, int(n_samples), checksum))
        self._io(self._main, "run parameters write", lambda c: c.db_write(I.DB_CONTROL, I.CTL_VALVE_MASK, params))
        deadline = time.monotonic() + self.start_heartbeat_wait_s
        refused: PlcCommandRejected | None = None
        while True:
            try:
                self._wait_heartbeat_seen(st, deadline)
            except PlcStateError:
                if refused is not None:  # the bound ran out after the PLC refused: its word is the answer
                    raise refused from None
                raise
            try:
                st = self._command(Command.START)
                break
            except PlcCommandRejected as err:
                # The PLC saw no heartbeat change in its last 500 ms (a stalled beat on a busy
                # host). A rejected START changes nothing on the PLC, so wait for the beat and
                # ask again, within the same bound.
                if err.result != CommandResult.NO_HEARTBEAT or time.monotonic() >= deadline:
                    raise
                refused = err
                st = self.status()
        self._run_in_flight = st.run_id
        return st.run_id

    def _heartbeat_resumes(self, deadline: float) -> bool:
        """A beat that is only late (a busy host, or the runner's lease just renewed) is waited for
        until ``deadline``; a heartbeat stopped on purpose, held back by the lease, or in doubt after
        an undelivered e-stop is not."""
        while time.monotonic() < deadline:
            if not self.connected or not self._hb_enabled or self._doubt or not self._gate_open():
                return False
            if self.heartbeat_running:
                return True
            self._wake.set()  # let the supervisor look now
            hook = self.on_poll
            if hook is not None:
                hook()
            time.sleep(self.poll_interval)
        return self.heartbeat_running

    # How long start_run waits for the PLC to see the host's heartbeat (after a CPU restart
    # it needs a beat that changes after its OB100; under load a beat may come late).
    start_heartbeat_wait_s = 2 * I.WATCHDOG_TIMEOUT_S

    def _wait_heartbeat_seen(self, before: StatusBlock, deadline: float) -> None:
        """Wait until a PLC cycle later than ``before`` reports the heartbeat as live.

        A status block that merely shows HEARTBEAT_OK can be stale: after STOP -> RUN the CPU
        reports RUN while the status DB still holds the last cycle before the STOP, and the
        restarted program accepts START only once it has seen the heartbeat change again.
        A later cycle count proves the block was written after ``before`` was read.
        """
        try:
            self._wait_status(
                "heartbeat check",
                lambda s: s.cycle_count != before.cycle_count and bool(s.flags & StatusFlags.HEARTBEAT_OK),
                max(deadline - time.monotonic(), 0.0),
            )
        except PlcTimeout:
            raise PlcStateError(
                f"cannot start a run: the PLC has not seen the host's heartbeat within "
                f"{self.start_heartbeat_wait_s:g} s"
            ) from None

    def wait_done(self, timeout: float, run_id: int | None = None) -> StatusBlock:
        """Wait until the run has played all its samples; any doubt zeroes the outputs.

        Raises PlcFault (e-stop, watchdog, ...), PlcRunAborted (stopped),
        PlcStopMode, PlcConnectionError or PlcTimeout."""
        run_id = self._run_in_flight if run_id is None else run_id
        if run_id is None:
            raise PlcStateError("no run in flight; start_run() first")
        try:
            def finished(s: StatusBlock) -> bool:
                if s.run_id != run_id:
                    raise PlcProtocolError(f"the PLC reports run {s.run_id}, not run {run_id}: another host started a run?")
                if s.state == State.FAULT:
                    raise PlcFault(f"run {run_id} ended in a fault: {_fault_text(s)}", s)
                if s.state == State.IDLE:
                    raise PlcRunAborted(f"run {run_id} was stopped after {s.sample_index} of {s.run_samples} samples", s)
                return s.state == State.DONE and s.sample_index >= s.run_samples

            st = self._wait_status(f"run {run_id}", finished, timeout)
        except (PlcFault, PlcRunAborted):
            self._run_in_flight = None
            raise
        except PlcConnectionError:
            raise  # the supervisor e-stops the run on reconnect; the watchdog acts meanwhile
        except BaseException as err:
            self.outputs_zero(f"waiting for run {run_id}: {err}")
            self._run_in_flight = None
            raise
        self._run_in_flight = None
        return st

    def stop(self) -> StatusBlock:
        """End a run early (outputs 0, state IDLE)."""
        st = self._command(Command.STOP)
        self._run_in_flight = None
        return st

    def reset(self) -> StatusBlock:
        """A person's reset: clear the e-stop request and any fault (the PLC refuses while an
        e-stop is still requested). Nothing but a person's act calls it (``POST /api/reset``, the
        dashboard's Reset, ``rig commission``); the runner's recovery calls ``recover_reset()``."""
        with self._cmd_lock:
            self._require_program("reset")
            if self._doubt:  # the pending e-stop first, so that it cannot land after this reset
                self._deliver_pending_estop()
            self._release_estop()
            st = self._command(Command.RESET)
            self._own_estop = None
            self._person_estop = False
            return st

    def _release_estop(self) -> bool:
        """Write DB100.Estop = 0 once the program has seen a set request; True if it was set."""
        raw = self._io(self._main, "e-stop word read", lambda c: c.db_read(I.DB_CONTROL, I.CTL_ESTOP, 2))
        if struct.unpack(">h", bytes(raw))[0] == 0:
            return False
        # never clear an e-stop the program has not seen yet (it is read once per cycle)
        self._wait_status("e-stop acknowledgement", lambda s: s.estop_active, self.command_timeout)
        zero = bytearray(2)
        self._io(self._main, "e-stop release", lambda c: c.db_write(I.DB_CONTROL, I.CTL_ESTOP, zero))
        return True

    def hold(self, st: StatusBlock | None = None) -> Hold | None:
        """What the PLC reports that keeps a run from starting (an e-stop, a fault), and whether
        only a person's reset clears it (rig.plc.holds); None: nothing."""
        st = self.status() if st is None else st
        raw = self._io(self._main, "control read", lambda c: c.db_read(I.DB_CONTROL, I.CTL_COMMAND, 6))
        command, _, estop_word = struct.unpack(">hhh", bytes(raw))
        own = None if self._person_estop else self._own_estop
        return hold_of(st, estop_word, bool(command & Command.ESTOP), own)

    def recover_reset(self) -> str:
        """The runner's recovery after a failed point: clear only what the host may clear itself
        (its own e-stop, ``interface.HOST_CLEARABLE_FAULTS``) and return what it cleared ("" if
        nothing was latched). PlcResetRequired, naming it, for an e-stop or a fault that only a
        person's ``reset()`` clears; then nothing is written."""
        with self._cmd_lock:
            self._require_program("recovery reset")
            persons = self._person_estops
            # a status written after this call: right after STOP -> RUN the DB still holds the
            # block from before the STOP (no fault yet), and a RESET would clear OB100's fault
            first = self.status()
            hold = self.hold(self._wait_status("recovery: a fresh status", lambda s: s.cycle_count != first.cycle_count,
                                               self.command_timeout))
            if hold is not None and hold.person:
                raise PlcResetRequired(f"recovery refused: {hold.reason}")
            if self._release_estop() and self._person_estops != persons:
                # a person's e-stop came while this one was released: put it back, clear nothing
                self.outputs_zero("a person's e-stop arrived during the recovery's reset")
                raise PlcResetRequired(f"recovery refused: a person's e-stop arrived during it; {PERSON_RESET}")
            self._command(Command.RESET)
            if self._person_estops != persons:  # it landed after the release: the PLC holds it (or refused RESET)
                raise PlcResetRequired(f"recovery refused: a person's e-stop arrived during it; {PERSON_RESET}")
            self._own_estop = None
            return hold.cleared if hold is not None else ""

    def estop(self, *, cause: str | None = None) -> None:
        """Emergency stop: one 2-byte write, on the safety connection (main as fallback).

        Returns as soon as the PLC has acknowledged the write (the program
        zeroes the outputs in the next cycle) or raises PlcConnectionError
        within about ``estop_budget`` + 5 ms; then the heartbeat is stopped so
        the watchdog zeroes the outputs.

        ``cause`` None (every caller but the safety path): a person's e-stop, which only a
        person's ``reset()`` clears. ``outputs_zero`` gives its reason: this host's own e-stop,
        which ``recover_reset()`` may clear."""
        if cause is None:  # before the write: a recovery that releases the e-stop meanwhile sees it
            self._person_estops += 1
            self._person_estop = True
        if self._program_problem is not None and not self._up:
            raise PlcProgramMismatch(f"e-stop: refused, nothing written: {self._down_reason}", self._program_problem)
        data = bytearray(struct.pack(">h", 1))
        errors = []
        for link in (self._safety, self._main):
            try:
                self._io(link, "e-stop", lambda c: self._write_fast(c, I.DB_CONTROL, I.CTL_ESTOP, data), lock_timeout=0.005)
                self._doubt = False
                if cause is not None and self._own_estop is None:
                    self._own_estop = cause
                return
            except PlcError as err:
                errors.append(f"{link.name}: {err}")
        self._doubt = True
        raise PlcConnectionError(
            "e-stop could not be delivered (" + "; ".join(errors) + "); the heartbeat is stopped, so the PLC watchdog "
            f"zeroes the outputs within {I.WATCHDOG_TIMEOUT_S * 1e3:g} ms"
        )

    def _deliver_pending_estop(self) -> None:
        """An e-stop that could not be delivered (both links held) is tried again once a beat,
        from the heartbeat's thread, until it lands. Meanwhile no beat goes out, so the watchdog
        has zeroed the outputs; once it lands the PLC holds the e-stop (a person's reset clears
        it, as for any e-stop) and the heartbeat beats again, so a reset can bring the rig back.
        Without this, a link that stayed up but busy left the heartbeat stopped for good and every
        start failed with "the heartbeat is not running"."""
        if self._program_problem is not None:
            return
        data = bytearray(struct.pack(">h", 1))
        for link in (self._safety, self._main):
            try:
                self._io(link, "pending e-stop", lambda c: self._write_fast(c, I.DB_CONTROL, I.CTL_ESTOP, data),
                         lock_timeout=0.005)
            except PlcError:
                continue
            self._doubt = False
            log.warning("the pending e-stop was delivered over the %s link: the PLC holds it until a person's "
                        "reset, and the heartbeat beats again", link.name)
            return

    def _write_fast(self, cli, db: int, start: int, data: bytearray) -> None:
        sock = cli.connection.socket if cli.connection is not None else None
        if sock is None:
            raise S7ConnectionError("not connected")
        old = sock.gettimeout()
        sock.settimeout(self.estop_budget)
        try:
            cli.db_write(db, start, data)
        finally:
            try:
                sock.settimeout(old)
            except OSError:
                pass

    def outputs_zero(self, reason: str) -> bool:
        """The safety path: e-stop now; if that cannot be delivered, stop the heartbeat. Never raises."""
        self.last_safety_reason = reason
        log.error("PLC outputs to 0 V: %s", reason)
        try:
            self.estop(cause=reason)
            return True
        except Exception as err:  # noqa: BLE001 - the safety path must not raise
            self._doubt = True
            log.error("e-stop not delivered (%s); relying on the PLC watchdog", err)
            return False


HEARTBEAT_NICE = -10


def _raise_thread_priority() -> None:
    """Give the heartbeat thread a higher scheduling priority than the rest of the process (Linux).

    The heartbeat shares the CPUs (and the interpreter lock) with the service's API threads; a
    busy API delayed a beat past the PLC's 500 ms watchdog (tests/perf/test_load.py). A higher
    priority lets the OS wake it first. It needs root or CAP_SYS_NICE; without, the thread keeps
    the default priority (docs/reliability.md)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), HEARTBEAT_NICE)
    except (OSError, AttributeError):  # not permitted, or not Linux
        log.info("heartbeat thread at the default priority (raising it needs CAP_SYS_NICE)")


def _fault_text(st: StatusBlock) -> str:
    text = I.FAULT_TEXT.get(st.fault, f"fault code {st.fault}")
    extra = []
    if st.watchdog_tripped:
        extra.append("watchdog tripped")
    if st.estop_active:
        extra.append("e-stop requested")
    return text + (f" ({', '.join(extra)})" if extra else "")
