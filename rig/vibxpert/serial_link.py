"""Receive VIBXPERT exports over RS-232 (pyserial).

The collector sends the same text as the export file. A frame runs from the
first non-blank line (the header's first line) to a line ``[End]``; blank
lines between frames are ignored. Each complete frame goes through
``parse_export`` exactly like a file, so the same rules and errors apply; the
source is named ``<serial PORT frame N>`` and the line numbers count from the
frame's first line.

Ports are opened with ``serial.serial_for_url``, so ``loop://``, ``socket://``
and a pty all work in place of a real COM port.
"""

from __future__ import annotations

import time

import serial

from rig.errors import ConfigError
from rig.vibxpert.errors import ExportFormatError
from rig.vibxpert.parser import parse_export
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.writer import format_export

END_LINE = "[End]"
_BOM = b"\xef\xbb\xbf"
DEFAULT_MAX_FRAME_BYTES = 64 * 1024 * 1024


def open_port(url: str, *, baudrate: int = 115200, **kwargs) -> serial.SerialBase:
    """Open ``url`` (``COM3``, ``/dev/ttyUSB0``, ``loop://``, ...) with a short read timeout."""
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=kwargs.pop("timeout", 0.05), **kwargs)
    except (serial.SerialException, ValueError) as e:
        raise ConfigError(f"serial port {url!r} cannot be opened: {e}") from None


def frame_bytes(export, *, line_ending: str = "\r\n", encoding: str = "utf-8", **fmt) -> bytes:
    """The bytes the collector sends for one export (an ExportRecord or its text), ``[End]`` included."""
    text = format_export(export, **fmt) if isinstance(export, ExportRecord) else str(export)
    lines = text.splitlines()
    if lines and lines[-1].strip().lower() == END_LINE.lower():
        lines.pop()
    return (line_ending.join(lines + [END_LINE]) + line_ending).encode(encoding)


def send_export(port: serial.SerialBase, export, **kw) -> int:
    """Write one framed export to an open port (what an emulated collector does). Returns bytes sent."""
    data = frame_bytes(export, **kw)
    port.write(data)
    port.flush()
    return len(data)


class SerialExportReader:
    """Read framed exports from a serial port, one record per ``read_record()``.

    ``idle_timeout_s`` is how long a frame may go without a byte before it is
    declared broken (an ExportFormatError; the reader then waits for the next
    frame). A frame bigger than ``max_frame_bytes`` is an error too.
    """

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = 115200,
        idle_timeout_s: float = 5.0,
        max_frame_bytes: int = DEFAULT_MAX_FRAME_BYTES,
    ):
        if isinstance(port, str):
            self.port = open_port(port, baudrate=baudrate)
            self.name = port
            self._own = True
        else:
            self.port = port
            self.name = getattr(port, "name", None) or getattr(port, "portstr", None) or "port"
            self._own = False
        if not idle_timeout_s > 0:
            raise ConfigError(f"serial idle timeout {idle_timeout_s!r} s must be positive")
        self.idle_timeout_s = float(idle_timeout_s)
        self.max_frame_bytes = int(max_frame_bytes)
        self.frames = 0  # frames started so far
        self._buf = bytearray()  # received, not yet split into lines
        self._frame: list[bytes] = []  # lines of the frame being received
        self._frame_size = 0
        self._last_rx = time.monotonic()

    # ---- context
    def close(self) -> None:
        if self._own:
            self.port.close()

    def __enter__(self) -> "SerialExportReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- reading
    @property
    def source(self) -> str:
        return f"<serial {self.name} frame {self.frames}>"

    def read_record(self, timeout_s: float | None = None) -> ExportRecord | None:
        """The next complete frame as a record; None if no frame started within ``timeout_s``.

        A frame that has started is always finished (or declared broken after
        ``idle_timeout_s`` without data), whatever ``timeout_s`` says.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            frame = self._take_frame()
            if frame is not None:
                return parse_export(frame, source=self.source)
            now = time.monotonic()
            in_frame = bool(self._frame) or bool(self._buf.strip())
            if in_frame and now - self._last_rx > self.idle_timeout_s:
                n = len(self._frame) + (1 if self._buf.strip() else 0)
                src = self.source
                self._frame, self._frame_size = [], 0
                self._buf.clear()
                raise ExportFormatError(
                    src,
                    max(n, 1),
                    f"the frame stopped after {n} line(s) without an [End] line "
                    f"(nothing received for {self.idle_timeout_s:g} s)",
                )
            if not in_frame and deadline is not None and now >= deadline:
                return None
            try:
                waiting = self.port.in_waiting
                chunk = self.port.read(max(1, min(waiting, 1 << 20)))
            except serial.SerialException as e:
                raise ExportFormatError(self.source, None, f"serial port error: {e}") from None
            if chunk:
                self._buf.extend(chunk)
                self._last_rx = time.monotonic()

    def _take_frame(self) -> bytes | None:
        """Move complete lines from the buffer into the frame; the frame's bytes once [End] arrived."""
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if self._frame_size + len(self._buf) > self.max_frame_bytes:
                    self._overflow()
                return None
            line = bytes(self._buf[: nl + 1])
            del self._buf[: nl + 1]
            bare = line.strip()
            if bare.startswith(_BOM):
                bare = bare[len(_BOM) :].strip()
            if not self._frame:
                if not bare:
                    continue  # blank lines between frames
                self.frames += 1
            self._frame.append(line)
            self._frame_size += len(line)
            if bare.lower() == END_LINE.lower().encode():
                frame = b"".join(self._frame)
                self._frame, self._frame_size = [], 0
                return frame
            if self._frame_size > self.max_frame_bytes:
                self._overflow()

    def _overflow(self) -> None:
        n, src = len(self._frame), self.source
        self._frame, self._frame_size = [], 0
        self._buf.clear()
        raise ExportFormatError(
            src, max(n, 1), f"the frame exceeds {self.max_frame_bytes} bytes without an [End] line"
        )
