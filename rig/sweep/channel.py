"""The rig process's side of the local channel (rig.protocol.channel): the command server and
the e-stop server. ``rig.api.channel.RigChannel`` is the client.

Both sockets are read by a thread each on non-blocking sockets (``LineServer``), with a total
deadline per line, a bound on its length, a cap on the unfinished lines (the oldest closed first)
and a check that the peer is this uid. A thread per connection let one client that trickled its
line hold the e-stop's only thread (every ``/api/estop`` a 503) and 2,000 held connections make
2,011 threads; a 60 MB partial line was read into memory.
"""

from __future__ import annotations

import logging
import os
import queue
import selectors
import socket
import struct
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from rig.errors import RigError
from rig.protocol import wire
from rig.protocol.channel import RemoteInvalid, _reply_bytes, _send_line
from rig.protocol.errors import ErrorKind

log = logging.getLogger(__name__)

BACKLOG = 256  # connections waiting to be accepted, per socket

# The command socket: a call line is small (a sweep request of 500 points is a few KB); replies
# (a diagnosis) may be large, but those the rig process writes.
COMMAND_READ_S = 5.0  # a client must deliver its whole call line within this of being accepted
MAX_CALL_BYTES = 256 * 1024  # a longer line is refused and its connection closed
COMMAND_PENDING = 64  # unfinished call lines read at once; one more drops the oldest
COMMAND_THREADS = 32  # calls served at once (a diagnosis, a start, an abort may each take seconds)
COMMAND_QUEUED = 64  # complete calls that may wait for a thread; beyond, a call is refused (busy)
REPLY_SEND_S = 10.0  # a reply the client does not take within this is given up
# The e-stop socket: one line of a few bytes, from the API's e-stop guard.
ESTOP_READ_S = 0.5  # a client of the e-stop socket must send its whole line within this (total)
MAX_ESTOP_BYTES = 4096
ESTOP_PENDING = 32
ACCEPTS_PER_TURN = 32


def peer_uid(sock: socket.socket) -> int | None:
    """The uid of the process at the other end of a unix socket (SO_PEERCRED), None if unknown."""
    try:
        creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except (OSError, AttributeError):
        return None
    _pid, uid, _gid = struct.unpack("3i", creds)
    return uid


def _refusal(message: str, kind: ErrorKind = ErrorKind.invalid, type_: str = "ChannelRefused") -> bytes:
    return _reply_bytes(wire.Reply(ok=False, error=wire.WireError(kind=kind, type=type_, message=message[:500]))) + b"\n"


def _try_send(conn: socket.socket, data: bytes) -> None:
    """As much of ``data`` as the socket takes now, without waiting (a refusal is best-effort)."""
    try:
        conn.setblocking(False)
        conn.send(data)
    except OSError:
        pass


class _Pending:
    __slots__ = ("buf", "deadline")

    def __init__(self, deadline: float):
        self.buf = bytearray()
        self.deadline = deadline


class LineServer:
    """A unix socket whose connections each send one line, read by one thread on non-blocking
    sockets, so that no client holds a thread while it sends (or trickles, or never ends) its line.

    Bounds, each a refusal that names it: a peer of another uid is refused at accept (SO_PEERCRED;
    the directory is private, but a socket's own check does not depend on that); the whole line
    must arrive within ``read_s`` of the accept (a total deadline: trickled bytes do not extend
    it); a line longer than ``max_line`` is refused as soon as it passes the bound, so a huge
    partial line costs at most that much memory; at most ``max_pending`` unfinished lines are read
    at once, and one more closes the oldest of them. A complete line goes to ``on_line(conn,
    line)`` (on this thread), which owns the connection from then on."""

    def __init__(self, path: Path, name: str, on_line: Callable[[socket.socket, bytes], None], *,
                 read_s: float, max_line: int, max_pending: int):
        self.path = Path(path)
        self.name = name
        self._on_line = on_line
        self.read_s, self.max_line, self.max_pending = read_s, max_line, max_pending
        self.uid = os.getuid()  # the only peer served
        self.refused_peers = 0
        self.timed_out = 0
        self.too_long = 0
        self.dropped = 0  # the oldest unfinished line, closed for a newcomer
        if self.path.exists():
            self.path.unlink()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(str(self.path))
        os.chmod(self.path, 0o600)
        self._sock.listen(BACKLOG)
        self._sock.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._sock, selectors.EVENT_READ)
        self._pending: OrderedDict[socket.socket, _Pending] = OrderedDict()  # oldest first
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self):
        self._thread.start()
        return self

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _loop(self) -> None:
        while not self._closed:
            now = time.monotonic()
            wait = 0.2
            if self._pending:
                wait = min(wait, max(0.0, next(iter(self._pending.values())).deadline - now))
            try:
                events = self._sel.select(wait)
            except (OSError, ValueError):
                if self._closed:
                    return
                raise
            for key, _ in events:
                if key.fileobj is self._sock:
                    self._accept()
                else:
                    self._read(key.fileobj)  # type: ignore[arg-type]
            self._expire(time.monotonic())
        for conn in list(self._pending):
            self._forget(conn)
            conn.close()

    def _accept(self) -> None:
        for _ in range(ACCEPTS_PER_TURN):
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                if self._closed:
                    return
                log.warning("%s: accept failed", self.name, exc_info=True)
                return
            uid = peer_uid(conn)
            if uid != self.uid:
                self.refused_peers += 1
                log.warning("%s: refused a connection from uid %s (this rig process serves uid %d only)",
                            self.name, uid, self.uid)
                _try_send(conn, _refusal(f"the rig channel serves only uid {self.uid}", ErrorKind.invalid))
                conn.close()
                continue
            if len(self._pending) >= self.max_pending:  # the oldest unfinished line makes room
                old = next(iter(self._pending))
                self.dropped += 1
                _try_send(old, _refusal(f"{self.max_pending} unfinished lines are open on {self.path.name}; "
                                        "the oldest is closed for a newcomer"))
                self._forget(old)
                old.close()
            conn.setblocking(False)
            self._pending[conn] = _Pending(time.monotonic() + self.read_s)
            self._sel.register(conn, selectors.EVENT_READ)
            self._read(conn)  # what has arrived already, at once

    def _forget(self, conn: socket.socket) -> None:
        self._pending.pop(conn, None)
        try:
            self._sel.unregister(conn)
        except (KeyError, ValueError, OSError):
            pass

    def _read(self, conn: socket.socket) -> None:
        p = self._pending.get(conn)
        if p is None:
            return
        try:
            chunk = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:  # the client went away before its line ended
            self._forget(conn)
            conn.close()
            return
        end = chunk.find(b"\n")
        if end < 0 and len(p.buf) + len(chunk) > self.max_line:
            self.too_long += 1
            self._forget(conn)
            _try_send(conn, _refusal(f"a line longer than {self.max_line} bytes is refused on {self.path.name}"))
            conn.close()
            return
        if end < 0:
            p.buf += chunk
            return
        line = bytes(p.buf) + chunk[:end]
        self._forget(conn)
        if len(line) > self.max_line:
            self.too_long += 1
            _try_send(conn, _refusal(f"a line longer than {self.max_line} bytes is refused on {self.path.name}"))
            conn.close()
            return
        try:
            self._on_line(conn, line)
        except Exception:  # noqa: BLE001 - one call's failure ends only its connection
            log.exception("%s: serving a line failed", self.name)
            conn.close()

    def _expire(self, now: float) -> None:
        while self._pending:
            conn, p = next(iter(self._pending.items()))
            if p.deadline > now:
                return
            self.timed_out += 1
            self._forget(conn)
            _try_send(conn, _refusal(f"no complete line within {self.read_s:g} s on {self.path.name}"))
            conn.close()

    def close(self) -> None:
        self._closed = True
        try:
            self._sock.close()
        except OSError:
            pass
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(2.0)
        try:
            self._sel.close()
        except (OSError, ValueError):
            pass
        try:
            self.path.unlink()
        except OSError:
            pass


class _DaemonPool:
    """At most ``size`` daemon threads, started as they are needed, serving a queue: a call that
    never returns (a diagnosis awaited for an hour) holds one thread and never an interpreter's exit
    (``concurrent.futures`` joins its threads at exit)."""

    def __init__(self, size: int, name: str):
        self.size, self.name = size, name
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._idle = 0  # idle threads less the jobs queued for them
        self._lock = threading.Lock()
        self._closed = False

    def submit(self, fn: Callable[..., None], *args) -> None:
        if self._closed:
            raise RuntimeError("the pool is closed")
        self._jobs.put((fn, args))
        with self._lock:
            if self._idle <= 0 and len(self._threads) < self.size:
                t = threading.Thread(target=self._work, name=f"{self.name}_{len(self._threads)}", daemon=True)
                self._threads.append(t)
                t.start()
            else:
                self._idle -= 1  # one idle thread takes this job

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, args = job
            try:
                fn(*args)
            except Exception:  # noqa: BLE001 - one call's failure ends only that call
                log.exception("%s: a call failed", self.name)
            with self._lock:
                self._idle += 1

    @property
    def threads(self) -> int:
        return len(self._threads)

    def close(self) -> None:
        self._closed = True
        for _ in self._threads:
            self._jobs.put(None)


class CommandServer:
    """Serves ``wire.Call`` lines with ``handle(command) -> result``: the lines are read by one
    thread (``LineServer``), the calls run in a bounded pool of ``COMMAND_THREADS`` threads, and
    beyond ``COMMAND_QUEUED`` calls waiting for one a call is refused as busy (503), so no number
    of clients makes more threads."""

    def __init__(self, path: Path, handle: Callable[[Any], Any], *, threads: int = COMMAND_THREADS,
                 queued: int = COMMAND_QUEUED, read_s: float = COMMAND_READ_S, max_line: int = MAX_CALL_BYTES,
                 max_pending: int = COMMAND_PENDING):
        self._handle = handle
        self._pool = _DaemonPool(threads, "rig-command")
        self._limit = threads + queued
        self._inflight = 0
        self._lock = threading.Lock()
        self.busy_refused = 0
        self.lines = LineServer(path, "rig-commands", self._accepted_line, read_s=read_s, max_line=max_line,
                                max_pending=max_pending)
        self.path = self.lines.path

    def start(self) -> "CommandServer":
        self.lines.start()
        return self

    def _accepted_line(self, conn: socket.socket, line: bytes) -> None:
        with self._lock:
            busy = self._inflight >= self._limit
            if not busy:
                self._inflight += 1
        if busy:
            self.busy_refused += 1
            _try_send(conn, _refusal(f"the rig process is busy: {self._limit} calls are running or waiting; retry",
                                     ErrorKind.unreachable, "RigBusy"))
            conn.close()
            return
        try:
            self._pool.submit(self._serve_one, conn, line)
        except RuntimeError:  # the pool is shut down: the rig process is stopping
            with self._lock:
                self._inflight -= 1
            conn.close()

    def _serve_one(self, sock: socket.socket, line: bytes) -> None:
        try:
            self._answer(sock, line)
        finally:
            with self._lock:
                self._inflight -= 1
            sock.close()

    def _answer(self, sock: socket.socket, line: bytes) -> None:
        try:
            call = wire.Call.model_validate_json(line)
            if call.protocol != wire.PROTOCOL:
                raise RemoteInvalid(f"the API speaks protocol {call.protocol}, this rig process {wire.PROTOCOL}")
            result = self._handle(call.command)
            if hasattr(result, "model_dump"):
                result = result.model_dump(mode="json")
            reply = wire.Reply(ok=True, result=result)
        except ValidationError as err:
            first = err.errors(include_url=False)[0] if err.error_count() else {"loc": (), "msg": str(err)}
            where = ".".join(str(x) for x in first.get("loc", ()))
            text = f"a malformed call on the rig channel: {where}: {first.get('msg', '')}".replace("\n", " ").replace("\r", " ")
            reply = wire.Reply(ok=False, error=wire.WireError(kind=ErrorKind.invalid, type="ValidationError",
                                                              message=text[:500]))
        except BaseException as err:  # noqa: BLE001 - every refusal goes back to the caller
            if not isinstance(err, RigError):
                log.exception("rig channel: the call failed")
            reply = wire.Reply(ok=False, error=wire.wire_error(err))
        try:
            sock.setblocking(True)
            sock.settimeout(REPLY_SEND_S)  # a total bound on sendall
            _send_line(sock, _reply_bytes(reply))
        except OSError:
            pass  # the caller went away (an API process killed mid-call): what was done stays done

    def close(self) -> None:
        self.lines.close()
        self._pool.close()


class EstopServer:
    """The e-stop socket: one thread of its own, never shared with the command socket's clients;
    nothing before the PLC write but reading the line (``LineServer``, its bounds tighter).

    ``act()`` zeroes the outputs (PLC e-stop) and returns an ``EstopResult``; ``after(result)``
    runs once the answer is sent (ending the sweep, logging the event)."""

    def __init__(self, path: Path, act: Callable[[], wire.EstopResult], after: Callable[[wire.EstopResult], None]):
        self._act, self._after = act, after
        self.lines = LineServer(path, "rig-estop", self._line, read_s=ESTOP_READ_S, max_line=MAX_ESTOP_BYTES,
                                max_pending=ESTOP_PENDING)
        self.path = self.lines.path
        self._prioritised = False

    def start(self) -> "EstopServer":
        self.lines.start()
        return self

    def _line(self, conn: socket.socket, line: bytes) -> None:
        if not self._prioritised:
            self._prioritised = True
            try:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -10)
            except (OSError, AttributeError):
                pass  # needs CAP_SYS_NICE; the thread still has no queue before it
        with conn:
            conn.setblocking(True)
            conn.settimeout(ESTOP_READ_S)
            try:
                wire.EstopCall.model_validate_json(line)
            except ValidationError as err:
                _safe_send(conn, wire.Reply(ok=False, error=wire.WireError(
                    kind=ErrorKind.invalid, type=type(err).__name__, message=f"not an e-stop call: {err}"[:500])))
                return
            try:
                result = self._act()
                reply = wire.Reply(ok=True, result=result.model_dump(mode="json"))
            except BaseException as err:  # noqa: BLE001 - the caller must learn that it failed
                result = None
                reply = wire.Reply(ok=False, error=wire.wire_error(err))
            _safe_send(conn, reply)
        if result is not None:
            try:
                self._after(result)
            except Exception:  # noqa: BLE001 - the outputs are at 0 already
                log.exception("after the e-stop")

    def close(self) -> None:
        self.lines.close()


def _safe_send(conn: socket.socket, reply: wire.Reply) -> None:
    try:
        _send_line(conn, _reply_bytes(reply))
    except OSError:
        pass

