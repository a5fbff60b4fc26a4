"""The store's connection layer: one SQLite connection to the file, its transactions, and the
translation of every SQLite failure into a ``StoreError`` naming the file and the operation.

Durability (docs/store.md): WAL journal with ``synchronous=FULL``, so a call that returned has
its data on disk, even across a power cut. A writer's open refuses a foreign or newer file before
anything writes to it, switches to WAL and migrates the schema (rig.store.schema); a reader's open
(``readonly=True``) never creates, migrates or writes.

Thread safety: one connection guarded by a lock; any thread may run a transaction.
"""

from __future__ import annotations

import os
import sqlite3
import stat
import threading
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import quote

from rig.store import schema
from rig.store.errors import NotFoundError, StoreError

BUSY_TIMEOUT_S = 10.0

_HINTS = (
    ("SQLITE_FULL", "the disk is full (or the database reached its size limit)"),
    ("SQLITE_READONLY", "the database is read-only (its file, folder or file system cannot be written)"),
    ("SQLITE_BUSY", f"another process kept the database locked for more than {BUSY_TIMEOUT_S:g} s"),
    ("SQLITE_LOCKED", "the database is locked"),
    ("SQLITE_CANTOPEN", "the file cannot be opened (does its folder exist and is it writable?)"),
    ("SQLITE_NOTADB", "the file is not an SQLite database"),
    ("SQLITE_CORRUPT", "the database file is damaged"),
    ("SQLITE_IOERR", "a disk I/O error occurred"),
    ("SQLITE_CONSTRAINT", "the data breaks a rule of the schema"),
)


def wrap(path: Path, operation: str, err: sqlite3.Error, wrote: bool) -> StoreError:
    """The ``StoreError`` that says what an SQLite failure means for ``operation``."""
    name = getattr(err, "sqlite_errorname", None)
    hint = next((h for prefix, h in _HINTS if name and name.startswith(prefix)), "database error")
    detail = f"{hint}: {err}"
    if wrote and name and name.startswith("SQLITE_IOERR"):
        # A failed fsync at COMMIT can leave a complete commit record in the
        # WAL that recovery will apply: the outcome is unknown.
        detail += "; this operation may or may not have been stored, check it after fixing the disk"
    elif wrote:
        detail += "; nothing of this operation was stored"
    return StoreError(path, operation, detail, sqlite_error=name)


def _private_file(path: Path) -> None:
    """Create the database file 0600 when missing (SQLite gives its -wal and -shm files the same
    mode), and take the group's write and everyone else's access away from an existing one this
    user owns (an older store was made 0644)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:
        for p in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):
            try:
                st = os.stat(p)
                if st.st_uid == os.geteuid() and st.st_mode & 0o027:
                    os.chmod(p, stat.S_IMODE(st.st_mode) & ~0o027)
            except OSError:
                pass  # not there, or not ours: SQLite's own open says what is wrong
        return
    except OSError:
        return  # a missing folder, a read-only disk: SQLite's open reports it with the path
    os.close(fd)


class Database:
    """The open database file at ``path`` (created if missing and migrated, unless ``readonly``)."""

    def __init__(self, path: str | os.PathLike[str], *, readonly: bool = False):
        self.path = Path(path)
        self.readonly = readonly
        self.lock = threading.RLock()
        self.conn: sqlite3.Connection | None = None
        self.migrated_from: int | None = None
        if readonly:
            self.conn = self._open_readonly()
            return
        if self.path.exists() and not os.access(self.path, os.W_OK):
            raise StoreError(
                self.path, "open for writing", "the database file is read-only; copy it to a writable place to use it"
            )
        _private_file(self.path)  # 0600: the sweeps, the diagnoses and the event log are nobody else's
        try:
            conn = sqlite3.connect(
                self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as err:
            raise wrap(self.path, "open", err, wrote=False) from err
        step = "open"
        try:
            conn.execute("PRAGMA foreign_keys = ON")
            # Refuse a foreign or newer file before anything (WAL switch, migration) writes to it.
            schema.check_compatible(self.path, *schema.read_version(conn))
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(self.path, "open", f"SQLite refused WAL mode (journal mode is {mode!r})")
            conn.execute("PRAGMA synchronous = FULL")
            step = "open (migrate the schema)"
            self.migrated_from, _ = schema.migrate(conn, self.path)
        except sqlite3.Error as err:
            conn.close()
            raise wrap(self.path, step, err, wrote=step != "open") from err
        except BaseException:
            conn.close()
            raise
        self.conn = conn

    def _open_readonly(self) -> sqlite3.Connection:
        """A reader's connection: never creates, migrates or writes the file (``mode=ro``,
        ``query_only``). The file must exist at this code's schema version; in WAL mode it
        reads a consistent snapshot while the writer goes on."""
        op = "open read-only"
        if not self.path.is_file():
            raise StoreError(self.path, op, "there is no database file (the service creates it when it starts)")
        try:
            conn = sqlite3.connect(
                f"file:{quote(os.fspath(self.path.resolve()))}?mode=ro", uri=True, timeout=BUSY_TIMEOUT_S,
                isolation_level=None, check_same_thread=False,
            )
        except sqlite3.Error as err:
            raise wrap(self.path, op, err, wrote=False) from err
        try:
            conn.execute("PRAGMA query_only = ON")
            version, app_id, n_objects = schema.read_version(conn)
            schema.check_compatible(self.path, version, app_id, n_objects)
            if version != schema.SCHEMA_VERSION:
                raise StoreError(self.path, op, f"the database has schema version {version}, this code reads "
                                 f"{schema.SCHEMA_VERSION}; open it once for writing (start the service) to migrate it")
        except sqlite3.Error as err:
            conn.close()
            raise wrap(self.path, op, err, wrote=False) from err
        except BaseException:
            conn.close()
            raise
        return conn

    def close(self) -> None:
        """Close the connection (idempotent). The last close checkpoints the WAL into the file."""
        with self.lock:
            if self.conn is not None:
                try:
                    self.conn.close()
                except sqlite3.Error as err:
                    raise wrap(self.path, "close", err, wrote=False) from err
                finally:
                    self.conn = None

    def connection(self, operation: str) -> sqlite3.Connection:
        if self.conn is None:
            raise StoreError(self.path, operation, "the store is closed")
        return self.conn

    @contextmanager
    def transaction(self, operation: str, begin: str, wrote: bool) -> Iterator[sqlite3.Connection]:
        """Run the block in one transaction under the lock; roll back on any error."""
        with self.lock:
            conn = self.connection(operation)
            try:
                conn.execute(begin)
                yield conn
                conn.execute("COMMIT")
            except BaseException as err:
                if conn.in_transaction:
                    try:
                        conn.execute("ROLLBACK")
                    except sqlite3.Error:
                        pass  # SQLite already rolled back (e.g. after SQLITE_FULL)
                if isinstance(err, sqlite3.Error):
                    raise wrap(self.path, operation, err, wrote=wrote) from err
                raise

    def write(self, operation: str) -> AbstractContextManager[sqlite3.Connection]:
        """One logical write = one IMMEDIATE transaction, rolled back on any error."""
        if self.readonly:
            raise StoreError(self.path, operation, "this store was opened read-only (a reader); nothing was stored")
        return self.transaction(operation, "BEGIN IMMEDIATE", wrote=True)

    def read(self, operation: str) -> AbstractContextManager[sqlite3.Connection]:
        """A read transaction: every query inside sees one snapshot."""
        return self.transaction(operation, "BEGIN", wrote=False)

    def one(self, conn: sqlite3.Connection, sql: str, args: tuple[Any, ...], operation: str, what: str) -> tuple[Any, ...]:
        """The one row ``sql`` finds; ``NotFoundError`` ("there is no {what}") when there is none."""
        row: tuple[Any, ...] | None = conn.execute(sql, args).fetchone()
        if row is None:
            raise NotFoundError(self.path, operation, f"there is no {what}")
        return row

    def exists(self, conn: sqlite3.Connection, table: str, ident: int, operation: str, what: str) -> None:
        """``NotFoundError`` unless ``table`` has a row with this id."""
        self.one(conn, f"SELECT 1 FROM {table} WHERE id = ?", (ident,), operation, what)

    def data_version(self) -> int:
        """SQLite's ``PRAGMA data_version`` of this connection: it changes whenever another
        connection (the rig process's writer) has committed since the last call, and costs no
        read of any table."""
        with self.lock:
            conn = self.connection("read the data version")
            try:
                return int(conn.execute("PRAGMA data_version").fetchone()[0])
            except sqlite3.Error as err:
                raise wrap(self.path, "read the data version", err, wrote=False) from err
