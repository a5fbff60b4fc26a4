"""Issue 25 item 5: the export folder may be a share other users write to, and the service may run
as root. A symlink or hard link is refused unread, quarantine/ must be a real directory we own, the
note is 0600, and no byte of a file reaches the reason a point shows without a token."""

from __future__ import annotations

import os
import stat

import numpy as np

from rig.sweep.inbox import ExportInbox, ExportRejected
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.watcher import QUARANTINE, ExportWatcher
from rig.vibxpert.writer import write_export

SECRET = "root:SECRET-HASH:0:0:root:/root:/bin/bash\n"


class Clock:
    now = 1000.0

    def __call__(self):
        return self.now


def _watch(folder):
    got, quarantined, clock = [], [], Clock()
    w = ExportWatcher(folder, lambda p, r: got.append(p), settle_s=1.0, clock=clock, on_quarantine=quarantined.append)
    return w, clock, got, quarantined


def _settle(w, clock):
    w.poll_once()
    clock.now += 0.5
    w.poll_once()
    clock.now += 1.0
    return w.poll_once()


def _secret(tmp_path):
    other = tmp_path / "root-only"
    other.mkdir()
    f = other / "shadow"
    f.write_text(SECRET)
    f.chmod(0o600)
    return f


def _reason(q) -> str:
    """The reason a point shows for a quarantined export (rig.sweep.inbox, served without a token)."""
    inbox = ExportInbox.__new__(ExportInbox)
    import threading

    inbox._cond, inbox._arrived, inbox._rejected, inbox.quarantined = threading.Condition(), {}, {}, 0
    inbox._on_quarantine(q)
    try:
        inbox.wait_for(int(q.original.stem.split("_")[-1]), 0.0)
    except ExportRejected as err:
        return str(err)
    raise AssertionError("no rejection")


def test_a_symlink_is_refused_unread_and_its_target_is_never_quoted(tmp_path):
    exports = tmp_path / "exports"
    exports.mkdir()
    secret = _secret(tmp_path)
    (exports / "run_000007.txt").symlink_to(secret)
    w, clock, got, quarantined = _watch(exports)
    _settle(w, clock)
    assert got == [] and len(quarantined) == 1
    q = quarantined[0]
    assert "symbolic link" in q.summary and "SECRET" not in q.summary
    assert q.path.is_symlink() and secret.read_text() == SECRET  # the link moved, the target untouched
    reason = _reason(q)
    assert "run 7" in reason and "symbolic link" in reason and "SECRET" not in reason and "root:" not in reason


def test_a_hard_link_is_refused(tmp_path):
    exports = tmp_path / "exports"
    exports.mkdir()
    secret = _secret(tmp_path)
    os.link(secret, exports / "run_000008.txt")
    w, clock, got, quarantined = _watch(exports)
    _settle(w, clock)
    assert got == [] and len(quarantined) == 1 and "hard links" in quarantined[0].summary
    assert "SECRET" not in _reason(quarantined[0])
    assert secret.read_text() == SECRET


def test_a_file_that_does_not_parse_is_never_quoted_in_the_reason_and_its_note_is_private(tmp_path):
    exports = tmp_path / "exports"
    exports.mkdir()
    (exports / "run_000009.txt").write_text(SECRET * 3)
    w, clock, got, quarantined = _watch(exports)
    _settle(w, clock)
    assert len(quarantined) == 1
    q = quarantined[0]
    reason = _reason(q)
    assert "does not parse and was moved to" in reason and "SECRET" not in reason
    assert stat.S_IMODE(os.stat(q.error_file).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(exports / QUARANTINE).st_mode) & 0o077 == 0


def test_a_quarantine_that_is_a_symlink_elsewhere_is_not_used(tmp_path):
    exports = tmp_path / "exports"
    exports.mkdir()
    elsewhere = tmp_path / "etc-cron.d"
    elsewhere.mkdir()
    (exports / QUARANTINE).symlink_to(elsewhere)
    (exports / "run_000010.txt").write_text("not an export\n")
    w, clock, got, quarantined = _watch(exports)
    _settle(w, clock)
    assert quarantined == [] and list(elsewhere.iterdir()) == []  # nothing moved or written there
    assert (exports / "run_000010.txt").exists()  # the file stays where it is (never lost)


def test_a_quarantine_others_may_write_to_is_not_used(tmp_path):
    exports = tmp_path / "exports"
    exports.mkdir()
    (exports / QUARANTINE).mkdir()
    (exports / QUARANTINE).chmod(0o777)
    (exports / "run_000011.txt").write_text("not an export\n")
    w, clock, got, quarantined = _watch(exports)
    _settle(w, clock)
    assert quarantined == [] and list((exports / QUARANTINE).iterdir()) == []


def test_a_plain_export_still_arrives(tmp_path):
    exports = tmp_path / "exports"
    exports.mkdir()
    write_export(exports / "run_000012.txt", ExportRecord("acceleration", "g", 2560.0, np.zeros(64)))
    w, clock, got, quarantined = _watch(exports)
    _settle(w, clock)
    assert got == [exports / "run_000012.txt"] and quarantined == []
