"""One service per store (rig/store/writer_lock.py): a second writer lock on a database is refused
naming the database and the holder's pid; released, it can be taken again; read-only opens take none.

flock locks belong to an open file description, so two WriterLocks in one process conflict as two
processes' would: the refusal itself needs no second process (tests/integration/test_store_writer_lock.py
has the crashed holder and two real services)."""

from __future__ import annotations

import os

import pytest

from rig.store import Store
from rig.store.writer_lock import StoreInUse, WriterLock, check_free, lock_path


def test_a_second_writer_is_refused_naming_the_database_and_the_holder(tmp_path):
    db = tmp_path / "demo.db"
    first = WriterLock(db).acquire()
    with pytest.raises(StoreInUse) as refused:
        WriterLock(db).acquire()
    text = str(refused.value)
    assert text.startswith(f"store {db}: ") and f"pid {os.getpid()}" in text and "in use by another rig service" in text
    with pytest.raises(StoreInUse):
        check_free(db, wait_s=0.0)
    first.release()
    with WriterLock(db) as again:  # released: the next service starts
        assert again.held
    check_free(db, wait_s=0.0)
    assert lock_path(db).read_text().strip() == str(os.getpid())


def test_read_only_opens_take_no_writer_lock(tmp_path):
    db = tmp_path / "rig.db"
    Store(db).close()  # create it
    with WriterLock(db):
        reader = Store(db, readonly=True)  # an API worker beside the rig process
        reader.close()
    reader = Store(db, readonly=True)
    try:
        with WriterLock(db) as lock:  # a reader open does not keep the service from starting
            assert lock.held
    finally:
        reader.close()


def test_a_missing_folder_holds_no_service(tmp_path):
    check_free(tmp_path / "not_yet" / "demo.db", wait_s=0.0)  # rig demo creates it later
    assert not (tmp_path / "not_yet").exists()
