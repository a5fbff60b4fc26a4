"""The local channel between the API process and the rig process: JSON lines over unix sockets.

Two sockets, in a directory only this user can enter:
- ``commands.sock``: a ``wire.Call`` per connection, answered by a ``wire.Reply``; a thread per
  connection in the rig process (a diagnosis may take seconds and must not hold the others);
- ``estop.sock``: the e-stop only, served by one thread of its own that calls the PLC's e-stop as
  soon as the line has arrived. Nothing else is ever queued there.

``RigChannel`` is the API side. A refusal of the rig comes back as the matching exception
(``raise_remote``), so the API's status mapping and its messages stay those of the rig.
"""

from __future__ import annotations

import logging
import os
import socket
import socketserver
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from rig.errors import RigError
from rig.plc.errors import PlcConnectionError
from rig.store.errors import StoreError
from rig.protocol.errors import ErrorKind
from rig.sweep import wire

log = logging.getLogger(__name__)

COMMANDS = "commands.sock"
ESTOP = "estop.sock"
ESTOP_READ_S = 0.5  # a client of the e-stop socket must send its line within this
BACKLOG = 256  # connections waiting to be accepted, per socket


# ------------------------------------------------------------------ errors on the API side


class RigUnavailable(PlcConnectionError):
    """The rig process does not answer (not started yet, restarting, or gone)."""


class RemoteInvalid(RigError, ValueError):
    """The rig process refused the call as invalid input."""


class RemoteConflict(RigError):
    """The call does not fit the rig's present state."""


class RemoteStoreError(StoreError):
    """The store refused the rig process's write (disk full, read-only, ...)."""

    def __init__(self, message: str, sqlite_error: str | None):
        RigError.__init__(self, message)
        self.path, self.operation, self.detail, self.sqlite_error = "", "", message, sqlite_error


class RemoteInternalError(RuntimeError):
    """The rig process failed unexpectedly while handling the call."""


def remote_error(e: wire.WireError) -> Exception:
    """The exception of the API side that stands for the rig's refusal ``e``: of the same kind
    (``wire.error_kind`` of it is ``e.kind``), so its HTTP status is the table's
    (rig.protocol.errors), and with the rig's own message."""
    from rig.sweep.paths import NotFound, PathOutsideRoot

    made: dict[ErrorKind, Callable[[], Exception]] = {
        ErrorKind.not_found: lambda: NotFound(e.message),
        ErrorKind.outside_root: lambda: PathOutsideRoot(e.message),
        ErrorKind.invalid: lambda: RemoteInvalid(e.message),
        ErrorKind.store: lambda: RemoteStoreError(e.message, e.sqlite_error),
        ErrorKind.unreachable: lambda: PlcConnectionError(e.message),
        ErrorKind.conflict: lambda: RemoteConflict(e.message),
        ErrorKind.internal: lambda: RemoteInternalError(e.message),
    }
    return made[e.kind]()


def raise_remote(e: wire.WireError) -> None:
    raise remote_error(e)


# ------------------------------------------------------------------ line I/O


def _read_line(sock: socket.socket, limit: int = wire.MAX_LINE_BYTES) -> bytes:
    buf = bytearray()
    while True:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("the other side closed the channel before the end of the line")
        buf += chunk
        if buf.endswith(b"\n"):
            return bytes(buf[:-1])
        if len(buf) > limit:
            raise ConnectionError(f"a channel line longer than {limit} bytes")


def _send_line(sock: socket.socket, data: bytes) -> None:
    sock.sendall(data + b"\n")


def _reply_bytes(reply: wire.Reply) -> bytes:
    return reply.model_dump_json().encode()


# ------------------------------------------------------------------ the rig side


OWNER_FILE = "owner.json"  # {"pid", "start"}: the process that made the directory (stale-directory clean-up)
PREFIX = "rig-channel-"


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks (/proc), which tells a live pid from a reused one."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def socket_dir(base: str | os.PathLike | None = None) -> Path:
    """A fresh private directory for the two sockets (0700), naming the process that owns it."""
    import json
    import tempfile

    d = Path(tempfile.mkdtemp(prefix=PREFIX, dir=base))
    fd = os.open(d / OWNER_FILE, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump({"pid": os.getpid(), "start": _start_time(os.getpid())}, f)
    return d


def _stale(d: Path, now: float) -> bool:
    import json

    try:
        owner = json.loads((d / OWNER_FILE).read_text())
        pid = int(owner["pid"])
    except FileNotFoundError:
        # made before owner files: stale when nothing changed in it for 10 min (a restarted rig
        # process re-creates its sockets) and nobody serves its socket
        if now - d.stat().st_mtime < 600:
            return False
        sock = d / "commands.sock"
        if len(os.fsencode(sock)) >= 108:  # longer than sun_path: no process can serve it there
            return True
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(1.0)
            try:
                s.connect(str(sock))
                return False
            except (FileNotFoundError, ConnectionRefusedError):
                return True
            except OSError:
                return False
    except (OSError, ValueError, KeyError, TypeError):
        return False  # not ours to judge
    start = _start_time(pid)
    return start is None or (owner.get("start") is not None and start != owner["start"])


def remove_stale_socket_dirs(base: str | os.PathLike | None = None) -> list[Path]:
    """Remove the channel directories of this user's services that are gone (a SIGKILLed ``rig
    serve`` leaves one, with its token record: issue 25). Only real directories owned by this
    user, whose owner process is dead (or, for one without an owner file, unchanged for 10 min
    with nobody serving its socket). Returns what was removed."""
    import shutil
    import stat as st_
    import tempfile

    root, removed, now, uid = Path(base or tempfile.gettempdir()), [], time.time(), os.getuid()
    for d in root.glob(PREFIX + "*"):
        try:
            info = os.lstat(d)
            if not st_.S_ISDIR(info.st_mode) or info.st_uid != uid or not _stale(d, now):
                continue
            shutil.rmtree(d)
            removed.append(d)
        except OSError as err:
            log.warning("cannot remove the stale channel directory %s: %s", d, err)
    if removed:
        log.info("removed %d stale channel directories: %s", len(removed), ", ".join(map(str, removed)))
    return removed


class CommandServer:
    """Serves ``wire.Call`` lines with ``handle(command) -> result``, a thread per connection."""

    def __init__(self, path: Path, handle: Callable[[Any], Any]):
        self.path = Path(path)
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self):
                outer._serve_one(self.request)

        class Server(socketserver.ThreadingUnixStreamServer):
            request_queue_size = BACKLOG  # socketserver's 5 refused a burst of API threads with EAGAIN

        self._handle = handle
        if self.path.exists():
            self.path.unlink()
        self._server = Server(str(self.path), Handler)
        self._server.daemon_threads = True
        os.chmod(self.path, 0o600)
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="rig-commands", daemon=True)

    def start(self) -> "CommandServer":
        self._thread.start()
        return self

    def _serve_one(self, sock: socket.socket) -> None:
        try:
            line = _read_line(sock)
        except (OSError, ConnectionError):
            return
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
            _send_line(sock, _reply_bytes(reply))
        except OSError:
            pass  # the caller went away (an API process killed mid-call): what was done stays done

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        try:
            self.path.unlink()
        except OSError:
            pass


class EstopServer:
    """The e-stop socket: one thread, sequential, nothing before the PLC write but reading the line.

    ``act()`` zeroes the outputs (PLC e-stop) and returns an ``EstopResult``; ``after(result)``
    runs once the answer is sent (ending the sweep, logging the event)."""

    def __init__(self, path: Path, act: Callable[[], wire.EstopResult], after: Callable[[wire.EstopResult], None]):
        self.path = Path(path)
        if self.path.exists():
            self.path.unlink()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(str(self.path))
        os.chmod(self.path, 0o600)
        self._sock.listen(BACKLOG)
        self._act, self._after = act, after
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="rig-estop", daemon=True)

    def start(self) -> "EstopServer":
        self._thread.start()
        return self

    def _loop(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -10)
        except (OSError, AttributeError):
            pass  # needs CAP_SYS_NICE; the thread still has no queue before it
        while not self._closed:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                if self._closed:
                    return
                continue
            with conn:
                conn.settimeout(ESTOP_READ_S)
                try:
                    wire.EstopCall.model_validate_json(_read_line(conn, 4096))
                except (OSError, ConnectionError, ValidationError) as err:
                    _safe_send(conn, wire.Reply(ok=False, error=wire.WireError(
                        kind=ErrorKind.invalid, type=type(err).__name__, message=f"not an e-stop call: {err}")))
                    continue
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
        self._closed = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        try:
            self.path.unlink()
        except OSError:
            pass


def _safe_send(conn: socket.socket, reply: wire.Reply) -> None:
    try:
        _send_line(conn, _reply_bytes(reply))
    except OSError:
        pass


# ------------------------------------------------------------------ the API side


class RigChannel:
    """The API's end: ``call(command)`` over the command socket, ``estop()`` over its own."""

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)

    @property
    def commands_path(self) -> Path:
        return self.directory / COMMANDS

    @property
    def estop_path(self) -> Path:
        return self.directory / ESTOP

    def _connect(self, path: Path, timeout: float) -> socket.socket:
        deadline = time.monotonic() + timeout
        while True:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            sock.settimeout(timeout)
            try:
                sock.connect(str(path))
                return sock
            except BlockingIOError:  # the backlog is full for a moment: a burst of callers
                sock.close()
                if time.monotonic() < deadline:
                    time.sleep(0.002)
                    continue
                err_text = "its socket's backlog stayed full"
            except OSError as err:
                sock.close()
                err_text = err.strerror or str(err)
            raise RigUnavailable(f"the rig process does not answer ({err_text}); it is not running or "
                                 "is restarting, and nothing was sent to the PLC") from None

    def call(self, command, timeout: float = 15.0) -> Any:
        sock = self._connect(self.commands_path, timeout)
        try:
            _send_line(sock, wire.Call(command=command).model_dump_json().encode())
            line = _read_line(sock)
        except (OSError, ConnectionError) as err:
            raise RigUnavailable(f"the rig process did not answer {command.op!r} ({err}); whether it acted is "
                                 "not known: GET /api/health and the sweep tell") from None
        finally:
            sock.close()
        return _result(line)

    def estop(self, timeout: float = 1.0) -> wire.EstopResult:
        why = "the PLC watchdog zeroes the outputs within 500 ms of a silent rig process"
        try:
            sock = self._connect(self.estop_path, timeout)
        except RigUnavailable as err:
            raise RigUnavailable(f"e-stop: {err}; {why}") from None
        try:
            _send_line(sock, wire.EstopCall().model_dump_json().encode())
            line = _read_line(sock, 1 << 20)
        except (OSError, ConnectionError) as err:
            raise RigUnavailable(f"the e-stop got no answer from the rig process within {timeout:g} s ({err}); {why}") from None
        finally:
            sock.close()
        return wire.EstopResult.model_validate(_result(line))



def _result(line: bytes):
    """A reply line's result, or the rig's refusal raised as the error it was."""
    reply = wire.Reply.model_validate_json(line)
    if not reply.ok:
        assert reply.error is not None
        raise_remote(reply.error)
    return reply.result
