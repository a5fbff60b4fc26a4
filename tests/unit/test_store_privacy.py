"""Issue 25 item 6: the database (and SQLite's -wal and -shm beside it) is made 0600, and an older
world-readable one is closed to other users when it is opened."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from rig.settings import Settings
from rig.store import Store


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_a_new_database_is_readable_by_its_owner_only(tmp_path):
    db = tmp_path / "rig.db"
    store = Store(db)
    try:
        store.create_sweep("s", {}, {}, "test", {})
        for f in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
            assert f.exists() and _mode(f) == 0o600, (f.name, oct(_mode(f)))
    finally:
        store.close()


def test_an_old_world_readable_database_is_closed_to_others(tmp_path):
    db = tmp_path / "rig.db"
    Store(db).close()
    os.chmod(db, 0o644)
    store = Store(db)
    try:
        assert _mode(db) & 0o077 == 0o040 and store.list_sweeps() == []  # 0640 at most, and still readable
    finally:
        store.close()


def test_the_token_is_taken_out_of_the_environment(monkeypatch):
    monkeypatch.setenv("RIG_API_TOKEN", "secret-token-123456")
    assert Settings().take_token() == "secret-token-123456"
    assert "RIG_API_TOKEN" not in os.environ
