"""The rig process's side of the local channel (rig.protocol.channel): the command server and
the e-stop server. ``rig.api.channel.RigChannel`` is the client.
"""

from __future__ import annotations

import logging
import os
import socket
import socketserver
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from rig.errors import RigError
from rig.protocol import wire
from rig.protocol.channel import RemoteInvalid, _read_line, _reply_bytes, _send_line
from rig.protocol.errors import ErrorKind

log = logging.getLogger(__name__)

ESTOP_READ_S = 0.5  # a client of the e-stop socket must send its line within this
BACKLOG = 256  # connections waiting to be accepted, per socket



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

