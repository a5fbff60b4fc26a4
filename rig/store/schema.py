"""The store's SQLite schema and its migrations (docs/store.md).

``MIGRATIONS[n]`` takes a database from schema version ``n`` to ``n + 1``: the script of
``rig/store/migrations/v{n + 1}.py``, whose docstring says why. The version is kept in
``PRAGMA user_version`` (0 = empty file). Migrations are only ever appended: a released script
is never edited, because databases in the field were built by it.

``migrate`` applies every missing script in one transaction, so a database is
either at its old version or fully at the new one, never in between. A
database newer than this code, or an SQLite file that is not a rig store, is
refused with a ``StoreError`` and left untouched.
"""

from __future__ import annotations

import os
import sqlite3

# The states are rig.protocol.states' (one table with their transitions), the valve modes and metric
# kinds rig.protocol.runs'; re-exported here.
from rig.protocol.states import POINT_STATES as POINT_STATES
from rig.protocol.states import SWEEP_STATES as SWEEP_STATES
from rig.protocol.states import PointState as PointState
from rig.protocol.states import SweepState as SweepState
from rig.protocol.runs import METRIC_KINDS as METRIC_KINDS
from rig.protocol.runs import VALVES as VALVES
from rig.protocol.runs import MetricKind as MetricKind
from rig.protocol.runs import Valves as Valves
from rig.store.errors import StoreError
from rig.store.migrations import SCRIPTS
from rig.store.migrations.common import APPLICATION_ID as APPLICATION_ID
from rig.store.migrations.common import check_in as check_in

# The scripts, one module per version (rig/store/migrations/vN.py, each with why it was made).
MIGRATIONS: list[str] = list(SCRIPTS)
SCHEMA_VERSION = len(MIGRATIONS)


def statements(script: str) -> list[str]:
    """Split an SQL script into complete statements (a trigger body stays whole)."""
    out, buf = [], ""
    for line in script.splitlines(keepends=True):
        buf += line
        if sqlite3.complete_statement(buf):
            if buf.strip():
                out.append(buf.strip())
            buf = ""
    if buf.strip():
        raise ValueError(f"incomplete SQL statement at the end of a migration: {buf.strip()[:60]!r}")
    return out


def read_version(conn: sqlite3.Connection) -> tuple[int, int, int]:
    """(user_version, application_id, number of schema objects) of an open database."""
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    app_id = conn.execute("PRAGMA application_id").fetchone()[0]
    n_objects = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
    return version, app_id, n_objects


def check_compatible(path: str | os.PathLike[str], version: int, app_id: int, n_objects: int) -> None:
    """Refuse a database this code must not touch."""
    if app_id not in (0, APPLICATION_ID) or (version == 0 and n_objects > 0):
        raise StoreError(path, "open", "the file is an SQLite database but not a rig store; it was left untouched")
    if version > SCHEMA_VERSION:
        raise StoreError(
            path,
            "open",
            f"the database has schema version {version}, newer than this rig software knows "
            f"(up to {SCHEMA_VERSION}); upgrade rig to use it. The file was left untouched",
        )


def migrate(conn: sqlite3.Connection, path: str | os.PathLike[str], target: int = SCHEMA_VERSION) -> tuple[int, int]:
    """Bring the database to ``target`` (SCHEMA_VERSION; an older one only to build an old
    database in a test) in one transaction; return (from, to).

    ``conn`` must be in autocommit mode (isolation_level=None). The write lock
    is taken before the version is read, so two processes opening the same
    file cannot both migrate it.
    """
    if not 0 <= target <= SCHEMA_VERSION:
        raise ValueError(f"schema version {target} is not one of 0 to {SCHEMA_VERSION}")
    conn.execute("BEGIN IMMEDIATE")
    try:
        version, app_id, n_objects = read_version(conn)
        check_compatible(path, version, app_id, n_objects)
        for n in range(version, target):
            for stmt in statements(MIGRATIONS[n]):
                conn.execute(stmt)
            conn.execute(f"PRAGMA user_version = {n + 1}")
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise
    return version, max(version, target)
