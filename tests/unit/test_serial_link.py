"""Exports over RS-232: framing to [End], through pyserial's loop:// and a pty pair."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
import serial

from rig.errors import ConfigError
from rig.vibxpert.errors import ExportFormatError
from rig.vibxpert.parser import parse_export
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.serial_link import SerialExportReader, frame_bytes, open_port, send_export
from rig.vibxpert.writer import format_export


def record(n=500, seed=0, unit="m/s²") -> ExportRecord:
    return ExportRecord("acceleration", unit, 2560.0, np.random.default_rng(seed).normal(size=n),
                        trigger_delay_s=1e-3, metadata={"Comment": f"seed {seed}"})


def in_thread(fn, *args, **kw) -> threading.Thread:
    """pyserial's loop:// buffers only 4 kB: the far end writes while we read, as a real link does."""
    th = threading.Thread(target=fn, args=args, kwargs=kw, daemon=True)
    th.start()
    return th


def test_frame_bytes_end_with_end_line():
    b = frame_bytes(record(n=3))
    assert b.endswith(b"\r\n[End]\r\n") and b.startswith(b"PRUFTECHNIK VIBXPERT II;Time waveform\r\n")
    assert parse_export(b).values.size == 3  # the parser accepts the framed text as is


def test_loop_records_in_sequence():
    with SerialExportReader("loop://", idle_timeout_s=2.0) as rx:
        def far_end():
            send_export(rx.port, record(seed=1))
            rx.port.write(b"\r\n\r\n")  # blank lines between frames are fine
            send_export(rx.port, record(seed=2, unit="g"), decimal=",", encoding="cp1252")

        th = in_thread(far_end)
        a = rx.read_record(timeout_s=5)
        b = rx.read_record(timeout_s=5)
        th.join(5)
        assert rx.read_record(timeout_s=0.1) is None  # nothing more
    np.testing.assert_allclose(a.values, record(seed=1).values, rtol=1e-8)
    np.testing.assert_allclose(b.values, record(seed=2).values, rtol=1e-8)
    assert a.trigger_delay_s == pytest.approx(1e-3)
    assert a.source == "<serial loop:// frame 1>" and b.source == "<serial loop:// frame 2>"
    assert b.unit == "g" and b.metadata["Comment"] == "seed 2"


def test_bad_frame_is_an_error_and_the_next_frame_still_reads():
    with SerialExportReader("loop://", idle_timeout_s=2.0) as rx:
        bad = format_export(record(n=20)).replace("Samples;20", "Samples;21")
        in_thread(lambda: (send_export(rx.port, bad), send_export(rx.port, record(n=30))))
        with pytest.raises(ExportFormatError) as ei:
            rx.read_record(timeout_s=5)
        assert ei.value.file == "<serial loop:// frame 1>" and "Samples says 21" in str(ei.value)
        assert ei.value.line == 6  # counted from the frame's first line
        assert rx.read_record(timeout_s=5).values.size == 30


def test_frame_without_end_times_out_as_an_error():
    with SerialExportReader("loop://", idle_timeout_s=0.3) as rx:
        text = frame_bytes(record(n=10))
        rx.port.write(text[: len(text) // 2])  # the collector stopped mid-frame
        with pytest.raises(ExportFormatError) as ei:
            rx.read_record(timeout_s=5)
        assert "without an [End] line" in str(ei.value) and "nothing received for 0.3 s" in str(ei.value)
        in_thread(send_export, rx.port, record(n=12))
        assert rx.read_record(timeout_s=5).values.size == 12


def test_oversized_frame():
    with SerialExportReader("loop://", idle_timeout_s=2.0, max_frame_bytes=2000) as rx:
        in_thread(send_export, rx.port, record(n=500))
        with pytest.raises(ExportFormatError, match="exceeds 2000 bytes"):
            rx.read_record(timeout_s=5)


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pty")
def test_pty_pair():
    master, slave = os.openpty()
    try:
        with SerialExportReader(os.ttyname(slave), baudrate=115200, idle_timeout_s=3.0) as rx:
            data = frame_bytes(record(n=2000, seed=5))

            def send():
                for i in range(0, len(data), 4096):  # in chunks, as a UART delivers it
                    os.write(master, data[i : i + 4096])

            th = threading.Thread(target=send)
            th.start()
            rec = rx.read_record(timeout_s=10)
            th.join(5)
        np.testing.assert_allclose(rec.values, record(n=2000, seed=5).values, rtol=1e-8)
        assert rec.source == f"<serial {os.ttyname(slave)} frame 1>"
    finally:
        os.close(master)
        os.close(slave)


def test_unopenable_port():
    with pytest.raises(ConfigError, match="cannot be opened"):
        open_port("/dev/definitely-not-a-port")
    with pytest.raises(ConfigError):
        SerialExportReader(serial.serial_for_url("loop://"), idle_timeout_s=0)
