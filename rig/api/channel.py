"""The API side of the local channel (rig.protocol.channel): ``RigChannel``, and the private
directory for the two sockets that the API process makes before it starts the rig process
(rig.api.supervisor).
"""

from __future__ import annotations

import logging
import os
import socket
import time
from pathlib import Path
from typing import Any

from rig.protocol import wire
from rig.protocol.channel import COMMANDS, ESTOP, RigUnavailable, _read_line, _send_line, raise_remote

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ the channel directory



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
    serve`` leaves one, with its token record). Only real directories owned by this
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
            try:
                _send_line(sock, wire.Call(command=command).model_dump_json().encode())
            except OSError:  # closed at once: a refusal (another uid, too many unfinished lines) may wait
                sock.settimeout(min(timeout, 0.5))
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

    async def estop_async(self, timeout: float = 1.0) -> wire.EstopResult:
        """``estop`` on the event loop's own non-blocking I/O, the whole exchange within ``timeout``:
        the caller's loop is never blocked, whatever the rig process does (a blocking call took
        ~0.93 s of the API's loop per press while a client trickled into the e-stop socket)."""
        import asyncio

        why = "the PLC watchdog zeroes the outputs within 500 ms of a silent rig process"
        writer = None
        try:
            async with asyncio.timeout(timeout):
                try:
                    reader, writer = await asyncio.open_unix_connection(str(self.estop_path), limit=1 << 20)
                except OSError as err:
                    raise RigUnavailable(f"e-stop: the rig process does not answer ({err.strerror or err}); it is not "
                                         f"running or is restarting, and nothing was sent to the PLC; {why}") from None
                writer.write(wire.EstopCall().model_dump_json().encode() + b"\n")
                await writer.drain()
                line = await reader.readuntil(b"\n")
        except TimeoutError:
            raise RigUnavailable(f"the e-stop got no answer from the rig process within {timeout:g} s; {why}") from None
        except (OSError, ConnectionError, asyncio.IncompleteReadError, asyncio.LimitOverrunError) as err:
            raise RigUnavailable(f"the e-stop got no answer from the rig process ({type(err).__name__}: {err}); "
                                 f"{why}") from None
        finally:
            if writer is not None:
                writer.close()
        return wire.EstopResult.model_validate(_result(line[:-1]))



def _result(line: bytes):
    """A reply line's result, or the rig's refusal raised as the error it was."""
    reply = wire.Reply.model_validate_json(line)
    if not reply.ok:
        assert reply.error is not None
        raise_remote(reply.error)
    return reply.result
