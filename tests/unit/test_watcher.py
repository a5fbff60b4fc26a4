"""Folder watcher: complete (stable) files go to the callback, bad ones to quarantine/, nothing is lost."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.watcher import QUARANTINE, ExportWatcher
from rig.vibxpert.writer import format_export, write_export


class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def record(n=256, seed=0) -> ExportRecord:
    return ExportRecord("acceleration", "g", 2560.0, np.random.default_rng(seed).normal(size=n))


def make_watcher(folder, settle=1.0):
    got, quarantined, failed = [], [], []
    clock = FakeClock()
    w = ExportWatcher(folder, lambda p, r: got.append((p, r)), settle_s=settle, clock=clock,
                      on_quarantine=quarantined.append, on_error=lambda p, e: failed.append((p, e)))
    return w, clock, got, quarantined, failed


def test_complete_file_goes_to_callback_once(tmp_path):
    w, clock, got, q, _ = make_watcher(tmp_path)
    write_export(tmp_path / "a.txt", record())
    assert w.poll_once() == []  # first sight: not yet known to be stable
    clock.now += 0.5
    assert w.poll_once() == []  # unchanged, but not for settle_s yet
    clock.now += 0.6
    assert w.poll_once() == [tmp_path / "a.txt"]
    assert len(got) == 1 and got[0][0] == tmp_path / "a.txt"
    np.testing.assert_allclose(got[0][1].values, record().values, rtol=1e-8)
    clock.now += 5
    assert w.poll_once() == [] and len(got) == 1  # handled once
    assert (tmp_path / "a.txt").exists()  # a good file stays where it is
    assert q == []


def test_growing_file_is_not_read_until_stable(tmp_path):
    w, clock, got, q, _ = make_watcher(tmp_path)
    text = format_export(record(n=2000)).encode()
    path = tmp_path / "growing.txt"
    cut = len(text) // 3
    path.write_bytes(text[:cut])  # half-written, ends mid-line: would not parse
    for part in (text[cut : 2 * cut], text[2 * cut :]):
        w.poll_once()
        clock.now += 2.0  # long pauses, but it keeps changing between polls
        with path.open("ab") as fh:
            fh.write(part)
        assert w.poll_once() == []
    assert got == [] and q == []
    clock.now += 2.0
    w.poll_once()
    assert len(got) == 1 and got[0][1].values.size == 2000 and q == []


def test_bad_file_is_quarantined_with_error_text(tmp_path):
    w, clock, got, q, _ = make_watcher(tmp_path, settle=0.0)
    bad = format_export(record()).replace("Unit;g", "Unit;furlong")
    (tmp_path / "bad.txt").write_text(bad, encoding="utf-8")
    w.poll_once()
    clock.now += 0.1
    assert w.poll_once() == [tmp_path / "bad.txt"]
    assert got == []
    moved = tmp_path / QUARANTINE / "bad.txt"
    assert not (tmp_path / "bad.txt").exists()
    assert moved.read_text(encoding="utf-8") == bad  # moved intact, never deleted
    note = (tmp_path / QUARANTINE / "bad.txt.error.txt").read_text(encoding="utf-8")
    assert "bad.txt, line 3" in note and "unknown unit 'furlong'" in note
    assert len(q) == 1 and q[0].path == moved and q[0].error.line == 3
    # a second bad file of the same name does not overwrite the first
    (tmp_path / "bad.txt").write_text("nonsense\n", encoding="utf-8")
    w.poll_once()
    clock.now += 0.1
    w.poll_once()
    assert moved.read_text(encoding="utf-8") == bad
    assert (tmp_path / QUARANTINE / "bad.1.txt").read_text() == "nonsense\n"
    assert (tmp_path / QUARANTINE / "bad.1.txt.error.txt").exists()


def test_hidden_partial_and_manifest_files_are_ignored(tmp_path):
    w, clock, got, q, _ = make_watcher(tmp_path, settle=0.0)
    (tmp_path / ".a.txt.part").write_text("half")
    (tmp_path / "b.txt.part").write_text("half")
    (tmp_path / "sweep.csv").write_text("file,frequency_hz,command_pct,valves\n")
    (tmp_path / "sub").mkdir()
    for _ in range(3):
        w.poll_once()
        clock.now += 1
    assert got == [] and q == [] and not (tmp_path / QUARANTINE).exists()


def test_callback_failure_is_reported_not_swallowed(tmp_path):
    failed = []
    clock = FakeClock()

    def boom(path, rec):
        raise RuntimeError("store is down")

    w = ExportWatcher(tmp_path, boom, settle_s=0.0, clock=clock, on_error=lambda p, e: failed.append((p, e)))
    write_export(tmp_path / "a.txt", record())
    w.poll_once()
    clock.now += 0.1
    w.poll_once()
    assert len(failed) == 1 and failed[0][0] == tmp_path / "a.txt" and "store is down" in str(failed[0][1])
    assert (tmp_path / "a.txt").exists()  # a good file is not quarantined for the callback's failure


def test_rewritten_file_is_processed_again(tmp_path):
    w, clock, got, _, _ = make_watcher(tmp_path, settle=0.0)
    write_export(tmp_path / "a.txt", record(n=100))
    w.poll_once()
    clock.now += 0.1
    w.poll_once()
    write_export(tmp_path / "a.txt", record(n=300))
    w.poll_once()
    clock.now += 0.1
    w.poll_once()
    assert [r.values.size for _, r in got] == [100, 300]


def test_background_thread(tmp_path):
    done = threading.Event()
    got = []

    def cb(path, rec):
        got.append(path.name)
        if len(got) == 2:
            done.set()

    with ExportWatcher(tmp_path, cb, poll_interval_s=0.02, settle_s=0.05) as w:
        write_export(tmp_path / "0001.txt", record(seed=1))
        write_export(tmp_path / "0002.txt", record(seed=2))
        assert done.wait(10), "watcher thread did not deliver both files"
    assert sorted(got) == ["0001.txt", "0002.txt"]
    assert w._thread is None


def test_missing_folder_and_bad_settings(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        ExportWatcher(tmp_path / "nope", lambda p, r: None)
    with pytest.raises(ConfigError, match="poll interval"):
        ExportWatcher(tmp_path, lambda p, r: None, poll_interval_s=0)
