"""The client's pure input checks, without a PLC: valve selections and waveform tables.

A wrong mapping here would drive the other valve, or send a table the SM332 cannot play; the
tests over S7 (test_plc_client.py, test_plc_upload_checks.py) only try a few values.
"""

from __future__ import annotations

import numpy as np
import pytest

from rig.model.table import MAX_TABLE_SAMPLES
from rig.plc import interface as I
from rig.plc.client import _valve_mask, validate_counts
from rig.plc.errors import PlcValueError


@pytest.mark.parametrize("given,mask", [
    ("single", 1), ("valve1", 1), ("valve2", 2), ("dual", 3), ("both", 3),
    ("SINGLE", 1), ("Valve1", 1), ("VALVE2", 2), ("Dual", 3), ("BOTH", 3),
    (1, 1), (2, 2), (3, 3), (np.int16(2), 2), (3.0, 3),
])
def test_valve_selections_map_to_the_documented_masks(given, mask):
    assert _valve_mask(given) == mask


@pytest.mark.parametrize("given", [0, 4, -1, 1.5, "triple", "", "valve3", None, [1]])
def test_other_valve_selections_are_refused_by_name(given):
    with pytest.raises(PlcValueError) as exc:
        _valve_mask(given)
    msg = str(exc.value)
    if isinstance(given, str):
        assert msg == (f"valve selection {given!r} must be one of single, valve1, valve2, dual, both "
                       "or a mask 1, 2, 3")
    else:
        assert msg == f"valve mask {given!r} must be 1 (valve 1), 2 (valve 2) or 3 (both)"


def test_a_table_within_range_passes_as_int16():
    counts = [0, I.MAX_COUNTS, -I.MAX_COUNTS, 5]
    out = validate_counts(counts)
    assert out.dtype == np.int16 and out.tolist() == counts
    assert validate_counts(np.array([1.0, -2.0])).tolist() == [1, -2]  # whole floats are fine
    assert validate_counts([7]).tolist() == [7]
    assert validate_counts(np.zeros(MAX_TABLE_SAMPLES)).size == MAX_TABLE_SAMPLES


@pytest.mark.parametrize("counts,message", [
    (np.zeros((2, 3)), "a waveform table is one-dimensional; got shape (2, 3)"),
    ([], f"a waveform table holds 1..{MAX_TABLE_SAMPLES} samples; got 0"),
    (np.zeros(MAX_TABLE_SAMPLES + 1), f"a waveform table holds 1..{MAX_TABLE_SAMPLES} samples; got {MAX_TABLE_SAMPLES + 1}"),
    ([0.0, 0.5], "table counts must be whole numbers; convert volts with upload_volts()"),
    ([0.0, float("nan")], "table counts must be whole numbers; convert volts with upload_volts()"),
    ([0.0, float("inf")], "table counts must be whole numbers; convert volts with upload_volts()"),
    ([0, 1, I.MAX_COUNTS + 1], f"table sample 2 = {I.MAX_COUNTS + 1} counts is beyond the SM332 range ±{I.MAX_COUNTS} (±10 V)"),
    ([-I.MAX_COUNTS - 1, 0], f"table sample 0 = {-I.MAX_COUNTS - 1} counts is beyond the SM332 range ±{I.MAX_COUNTS} (±10 V)"),
    ([0, 40000, -50000], f"table sample 2 = -50000 counts is beyond the SM332 range ±{I.MAX_COUNTS} (±10 V)"),
])
def test_bad_tables_are_refused_with_what_is_wrong(counts, message):
    with pytest.raises(PlcValueError) as exc:
        validate_counts(counts)
    assert str(exc.value) == message


def test_run_length_is_checked_before_anything_is_sent():
    """1..2**31 - 1 samples (a DINT); checked locally, so an unconnected client shows it."""
    from rig.plc.client import PlcClient
    from rig.plc.errors import PlcStateError

    cli = PlcClient()
    for n in (1, 2**31 - 1):  # within range: refused only for want of a verified table
        with pytest.raises(PlcStateError, match="no verified table upload"):
            cli.start_run(1, n)
    for n in (0, -1, 2**31, 2**32 - 1):
        with pytest.raises(PlcValueError) as exc:
            cli.start_run(1, n)
        assert str(exc.value) == f"run length {n} must be 1..2147483647 samples"
    for n in (10.5, True, "100"):
        with pytest.raises(PlcValueError, match="must be a whole number of samples"):
            cli.start_run(1, n)


class _RecordingLink:
    """The snap7 client under ``PlcClient._io``: a DB of bytes, and every request's offset and size."""

    def __init__(self, data: bytes):
        self.data = bytearray(data)
        self.reads: list[tuple[int, int, int]] = []
        self.writes: list[tuple[int, int, int]] = []

    def db_read(self, db, start, size):
        self.reads.append((db, start, size))
        return bytearray(self.data[start:start + size])

    def db_write(self, db, start, data):
        self.writes.append((db, start, len(data)))
        self.data[start:start + len(data)] = data


def _linked_client(link):
    from rig.plc.client import PlcClient

    cli = PlcClient()
    cli._closed, cli._up = False, True
    cli._main.cli = link
    return cli


def test_reads_are_chunked_to_what_a_240_byte_pdu_answers_in_whole_ints():
    """A read answer carries at most PDU - 18 bytes of data (the read overhead snap7 reserves):
    222 at the CPU 314's 240, an even number, so no INT is split, and no more requests than needed.
    The emulator refuses oversized requests but not oversized answers, so only this shows it."""
    raw = bytes(range(256)) * 4  # 1024 bytes
    link = _RecordingLink(raw)
    cli = _linked_client(link)
    assert cli.pdu_length == 240
    assert cli._read_chunked(I.DB_WAVEFORM, 0, 1000) == raw[:1000]
    assert link.reads == [(I.DB_WAVEFORM, off, n) for off, n in
                          ((0, 222), (222, 222), (444, 222), (666, 222), (888, 112))]


def test_writes_are_chunked_to_what_a_240_byte_pdu_carries_in_whole_ints():
    """A write request carries at most PDU - 35 bytes of data (the write overhead snap7 reserves):
    205 at 240, rounded down to 204 so that no INT is split."""
    link = _RecordingLink(bytes(1024))
    cli = _linked_client(link)
    data = bytes(range(256)) * 2  # 512 bytes
    assert cli._write_chunked(I.DB_WAVEFORM, 100, data) == 3
    assert link.writes == [(I.DB_WAVEFORM, 100, 204), (I.DB_WAVEFORM, 304, 204), (I.DB_WAVEFORM, 508, 104)]
    assert bytes(link.data[100:612]) == data


class _RefusingLink(_RecordingLink):
    """Refuses the request that starts at byte ``at``."""

    def __init__(self, data: bytes, at: int):
        super().__init__(data)
        self.at = at

    def db_read(self, db, start, size):
        if start == self.at:
            raise RuntimeError("CLI : address out of range")
        return super().db_read(db, start, size)

    def db_write(self, db, start, data):
        if start == self.at:
            raise RuntimeError("CLI : address out of range")
        return super().db_write(db, start, data)


def test_a_refused_chunk_is_named_by_its_db_and_byte_offset():
    from rig.plc.errors import PlcProtocolError

    cli = _linked_client(_RefusingLink(bytes(1024), at=10 + 222))
    with pytest.raises(PlcProtocolError) as exc:
        cli._read_chunked(I.DB_WAVEFORM, 10, 600)
    assert str(exc.value) == (f"read DB{I.DB_WAVEFORM}.232: the PLC refused or sent an unexpected answer: "
                              "CLI : address out of range")
    cli = _linked_client(_RefusingLink(bytes(1024), at=10 + 204))
    with pytest.raises(PlcProtocolError) as exc:
        cli._write_chunked(I.DB_WAVEFORM, 10, bytes(600))
    assert str(exc.value) == (f"write DB{I.DB_WAVEFORM}.214: the PLC refused or sent an unexpected answer: "
                              "CLI : address out of range")
