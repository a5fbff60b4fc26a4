"""Stale channel directories (issue 25): a SIGKILLed service leaves its private directory, with
its token record, in /tmp; the next start removes those whose owner process is gone, and
nothing else."""

from __future__ import annotations

import json
import os

from rig.api.channel import OWNER_FILE, remove_stale_socket_dirs, socket_dir


def test_only_the_directories_of_dead_owners_are_removed(tmp_path):
    live = socket_dir(tmp_path)  # this process owns it
    assert json.loads((live / OWNER_FILE).read_text())["pid"] == os.getpid()
    reused = socket_dir(tmp_path)  # the pid lives, but its start time is another process's: reused
    (reused / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "start": "1"}))
    (reused / "token.json").write_text("{}")
    fresh_unowned = tmp_path / "rig-channel-old-version"  # no owner file, just made: not judged stale
    fresh_unowned.mkdir()
    unreadable = socket_dir(tmp_path)
    (unreadable / OWNER_FILE).write_text("not json")
    other = tmp_path / "not-a-channel"
    other.mkdir()
    removed = remove_stale_socket_dirs(tmp_path)
    assert removed == [reused]
    assert not reused.exists()
    assert live.exists() and fresh_unowned.exists() and unreadable.exists() and other.exists()


def test_an_old_unowned_directory_that_nobody_serves_is_removed(tmp_path):
    old = tmp_path / "rig-channel-abandoned"
    old.mkdir()
    (old / "token.json").write_text("{}")
    an_hour_ago = os.stat(old).st_mtime - 3600
    os.utime(old, (an_hour_ago, an_hour_ago))
    assert remove_stale_socket_dirs(tmp_path) == [old]
