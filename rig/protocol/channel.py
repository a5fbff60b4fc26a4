"""The local channel between the API process and the rig process: JSON lines over unix sockets.

Two sockets, in a directory only this user can enter:
- ``commands.sock``: a ``wire.Call`` per connection, answered by a ``wire.Reply``; the lines are
  read by one thread, the calls run in a bounded pool in the rig process (a diagnosis may take
  seconds and must not hold the others; rig.sweep.channel gives the bounds);
- ``estop.sock``: the e-stop only, served by one thread of its own that calls the PLC's e-stop as
  soon as the line has arrived. Nothing else is ever queued there.

This module is what both ends share: the socket names, the line framing, and the refusals as
exceptions. ``rig.api.channel.RigChannel`` is the API side (and the channel directory it makes);
``rig.sweep.channel`` holds the servers of the rig process. A refusal of the rig comes back as the
matching exception (``raise_remote``), so the API's status mapping and its messages stay those of
the rig.
"""

from __future__ import annotations

import socket
from collections.abc import Callable

from rig.errors import RigError
from rig.plc.errors import PlcConnectionError
from rig.protocol import wire
from rig.protocol.errors import ErrorKind, NotFound, PathOutsideRoot
from rig.store.errors import StoreError

COMMANDS = "commands.sock"
ESTOP = "estop.sock"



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
