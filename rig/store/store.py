"""The sweep store: one SQLite file holding every sweep, its runs and their results.

Durability (docs/store.md): WAL journal with ``synchronous=FULL``, so a call
that returned has its data on disk, even across a power cut. Every public
write is one transaction: it is stored whole or not at all, and any SQLite
failure (full disk, read-only file, lock timeout) becomes a ``StoreError``
naming the file and the operation.

Thread safety: one connection guarded by a lock; any thread may call any
method. Calls block (each write waits for an fsync), so an asyncio app calls
them through ``asyncio.to_thread`` or an executor.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import stat
import sqlite3
import threading
import time
import zlib
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path, PurePosixPath, PureWindowsPath
from urllib.parse import quote

import numpy as np

from rig.model.metrics import QUANTITIES
from rig.model.table import DEFAULT_PERIODS, SETTLING_PERIODS
# The states and their transitions are one table (rig.protocol.states): a sweep in a terminal
# state is finished for good; one in a live state when the service stopped is interrupted.
from rig.protocol import states
from rig.protocol.events import LogKind
from rig.protocol.states import TERMINAL_SWEEP_STATES as TERMINAL_SWEEP_STATES
from rig.store import schema
from rig.store.errors import NotFoundError, StoreError
from rig.store.schema import METRIC_KINDS, POINT_STATES, SWEEP_STATES, VALVES
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import SweepRun

# The manifest of a sweep folder; no run may take its name.
MANIFEST_NAME = "sweep.csv"
BUSY_TIMEOUT_S = 10.0
_COMPRESSION_LEVEL = 6


# One record type describes a run, in a sweep folder and in the store: the manifest row
# (file, frequency, command, valves, periods) and its export record. ``FolderRun`` is its
# old name here.
FolderRun = SweepRun


def _refused(what: str, ident: int, previous: str, state: str, table) -> str:
    """Why the table refuses ``previous`` -> ``state`` (rig.protocol.states)."""
    allowed = ", ".join(table[previous]) or "none: it is finished"
    return f"{what} {ident} is {previous} and cannot become {state} (from {previous} it may become: {allowed})"


def utc_now() -> str:
    """The current time, UTC, ISO 8601 with microseconds (e.g. 2025-01-10T14:32:05.123456+00:00)."""
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


# ---------------------------------------------------------------- encoding


def encode_array(a: np.ndarray) -> bytes:
    """Lossless, compressed: zlib of the array's .npy bytes (dtype and shape kept)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)
    return zlib.compress(buf.getvalue(), _COMPRESSION_LEVEL)


def decode_array(blob: bytes) -> np.ndarray:
    """Inverse of ``encode_array``; zlib's checksum catches a damaged blob."""
    return np.load(io.BytesIO(zlib.decompress(blob)), allow_pickle=False)


def _samples(values, what: str) -> np.ndarray:
    a = np.asarray(values)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{what}: samples must be a non-empty 1-D array, got shape {a.shape}")
    kind = a.dtype.kind
    lossless = (
        (kind == "f" and a.dtype.itemsize <= 8)
        or (kind in "iu" and (a.dtype.itemsize <= 4 or bool(np.all(np.abs(a.astype(object)) <= 2**53))))
        or kind == "b"
    )
    if not lossless:
        raise ValueError(f"{what}: samples of dtype {a.dtype} cannot be stored as float64 without loss")
    return np.ascontiguousarray(a, dtype="<f8")


def _sha256(samples: np.ndarray) -> str:
    return hashlib.sha256(samples.tobytes()).hexdigest()


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _dumps(obj, what: str) -> str:
    if not isinstance(obj, dict):
        raise ValueError(f"{what} must be a dict, got {type(obj).__name__}")
    try:
        return json.dumps(obj, default=_json_default, ensure_ascii=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{what} cannot be stored as JSON: {err}") from None


def _finite(x, what: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{what} {x!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} {x!r} must be finite")
    return v


def _command(x, what: str) -> float:
    c = _finite(x, what)
    if not 0 <= c <= 100:
        raise ValueError(f"{what} {x!r} % is outside 0–100 %")
    return c


def check_file_name(name: str) -> str:
    """A run's file name must be a plain name that is safe to create in a sweep folder."""
    if not isinstance(name, str) or not name or name in (".", ".."):
        raise ValueError(f"run file name {name!r} is empty or not a file name")
    if (
        PurePosixPath(name).name != name
        or PureWindowsPath(name).name != name
        or any(ord(c) < 32 or ord(c) == 127 for c in name)
    ):
        raise ValueError(f"run file name {name!r} must be a plain file name (no folder, drive or control character)")
    if name.casefold() == MANIFEST_NAME:
        raise ValueError(f"run file name {name!r} is the sweep folder's manifest")
    return name


# ---------------------------------------------------------------- errors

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


def _wrap(path: Path, operation: str, err: sqlite3.Error, wrote: bool) -> StoreError:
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


# ---------------------------------------------------------------- store


# The live event log's retention (``stream``, docs/store.md): the last STREAM_KEEP_EVENTS events,
# none older than STREAM_KEEP_S, pruned every STREAM_PRUNE_EVERY appends. Each sweep's own
# record (``events``) is kept for good; ``stream`` only carries events to the API processes, whose
# SSE clients resume from at most the last 10,000 (rig.sweep.events.EventBus history).
STREAM_KEEP_EVENTS = 50_000
STREAM_KEEP_S = 30 * 86400.0
STREAM_PRUNE_EVERY = 1000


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


class Store:
    """The sweep database at ``path`` (created if missing, migrated on open).

    Opening does not change any sweep's state: the service calls
    ``mark_interrupted_on_startup()`` once when it starts. (Other openers, such
    as ``rig export`` while the service runs, must not.)
    """

    def __init__(self, path: str | os.PathLike, *, readonly: bool = False):
        self.path = Path(path)
        self.readonly = readonly
        self._lock = threading.RLock()
        self._conn: sqlite3.Connection | None = None
        self.migrated_from = None
        if readonly:
            self._conn = self._open_readonly()
            return
        if self.path.exists() and not os.access(self.path, os.W_OK):
            raise StoreError(
                self.path, "open for writing", "the database file is read-only; copy it to a writable place to use it"
            )
        _private_file(self.path)  # 0600: the sweeps, the diagnoses and the event log are nobody else's (issue 25)
        try:
            conn = sqlite3.connect(
                self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as err:
            raise _wrap(self.path, "open", err, wrote=False) from err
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
            raise _wrap(self.path, step, err, wrote=step != "open") from err
        except BaseException:
            conn.close()
            raise
        self._conn = conn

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
            raise _wrap(self.path, op, err, wrote=False) from err
        try:
            conn.execute("PRAGMA query_only = ON")
            version, app_id, n_objects = schema.read_version(conn)
            schema.check_compatible(self.path, version, app_id, n_objects)
            if version != schema.SCHEMA_VERSION:
                raise StoreError(self.path, op, f"the database has schema version {version}, this code reads "
                                 f"{schema.SCHEMA_VERSION}; open it once for writing (start the service) to migrate it")
        except sqlite3.Error as err:
            conn.close()
            raise _wrap(self.path, op, err, wrote=False) from err
        except BaseException:
            conn.close()
            raise
        return conn

    # ------------------------------------------------------------ plumbing

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({os.fspath(self.path)!r}{'' if self._conn else ', closed'})"

    def close(self) -> None:
        """Close the connection (idempotent). The last close checkpoints the WAL into the file."""
        with self._lock:
            if self._conn is not None:
                try:
                    self._conn.close()
                except sqlite3.Error as err:
                    raise _wrap(self.path, "close", err, wrote=False) from err
                finally:
                    self._conn = None

    def _connection(self, operation: str) -> sqlite3.Connection:
        if self._conn is None:
            raise StoreError(self.path, operation, "the store is closed")
        return self._conn

    @contextmanager
    def _transaction(self, operation: str, begin: str, wrote: bool) -> Iterator[sqlite3.Connection]:
        """Run the block in one transaction under the lock; roll back on any error."""
        with self._lock:
            conn = self._connection(operation)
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
                    raise _wrap(self.path, operation, err, wrote=wrote) from err
                raise

    def _write(self, operation: str):
        """One logical write = one IMMEDIATE transaction, rolled back on any error."""
        if self.readonly:
            raise StoreError(self.path, operation, "this store was opened read-only (a reader); nothing was stored")
        return self._transaction(operation, "BEGIN IMMEDIATE", wrote=True)

    def _read(self, operation: str):
        """A read transaction: every query inside sees one snapshot."""
        return self._transaction(operation, "BEGIN", wrote=False)

    def _one(self, conn, sql: str, args: tuple, operation: str, what: str) -> tuple:
        row = conn.execute(sql, args).fetchone()
        if row is None:
            raise NotFoundError(self.path, operation, f"there is no {what}")
        return row

    @staticmethod
    def _event(conn, sweep_id: int, kind: str, payload: dict, ts: str) -> int:
        cur = conn.execute(
            "INSERT INTO events (sweep_id, ts, kind, payload_json) VALUES (?, ?, ?, ?)",
            (sweep_id, ts, kind, _dumps(payload, "event payload")),
        )
        return int(cur.lastrowid)

    # ------------------------------------------------------------ sweeps

    def create_sweep(
        self, label: str, request: dict, config: dict, software_version: str, plc_identity: dict,
        *, model_id: int | None = None, confirms_model_id: int | None = None,
    ) -> int:
        """A new sweep in state ``queued``, with JSON snapshots of request, config and PLC identity,
        and the model version its live simulation runs (and the one it confirms; rig.store.models)."""
        row = (
            str(label),
            _dumps(request, "request"),
            _dumps(config, "config"),
            str(software_version),
            _dumps(plc_identity, "PLC identity"),
        )
        with self._write("create sweep") as conn:
            sweep_id = self._insert_sweep(conn, *row, state="queued")
            if model_id is not None or confirms_model_id is not None:
                conn.execute("UPDATE sweeps SET model_id = ?, confirms_model_id = ? WHERE id = ?",
                             (model_id, confirms_model_id, sweep_id))
            return sweep_id

    def _insert_sweep(self, conn, label, request_json, config_json, software_version, plc_json, state) -> int:
        now = utc_now()
        cur = conn.execute(
            "INSERT INTO sweeps (label, state, request_json, config_json, software_version, plc_identity_json,"
            " created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (label, state, request_json, config_json, software_version, plc_json, now, now),
        )
        sweep_id = int(cur.lastrowid)
        self._event(conn, sweep_id, LogKind.sweep_state, {"state": state, "previous": None, "reason": None}, now)
        return sweep_id

    def set_sweep_state(self, sweep_id: int, state: str, reason: str | None = None) -> None:
        """Move a sweep to ``state`` (logged as a ``sweep_state`` event).

        ``started_at`` is set when it first enters ``running``, ``finished_at``
        when it enters done/aborted/failed; those three are final.
        """
        if state not in SWEEP_STATES:
            raise ValueError(f"sweep state {state!r} is not one of {', '.join(SWEEP_STATES)}")
        op = f"set sweep {sweep_id} state to {state}"
        with self._write(op) as conn:
            (previous,) = self._one(conn, "SELECT state FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            if previous in TERMINAL_SWEEP_STATES:
                raise StoreError(self.path, op, f"sweep {sweep_id} is {previous}; a finished sweep cannot change state")
            if not states.sweep_may_go(previous, state):
                raise StoreError(self.path, op, _refused("sweep", sweep_id, previous, state, states.SWEEP_TRANSITIONS))
            now = utc_now()
            terminal = ", ".join("?" * len(TERMINAL_SWEEP_STATES))
            conn.execute(
                "UPDATE sweeps SET state = ?, state_reason = ?, updated_at = ?,"
                " started_at = CASE WHEN ? = 'running' AND started_at IS NULL THEN ? ELSE started_at END,"
                f" finished_at = CASE WHEN ? IN ({terminal}) AND finished_at IS NULL"
                "   THEN ? ELSE finished_at END"
                " WHERE id = ?",
                (state, reason, now, state, now, state, *TERMINAL_SWEEP_STATES, now, sweep_id),
            )
            self._event(conn, sweep_id, LogKind.sweep_state, {"state": state, "previous": previous, "reason": reason}, now)

    def mark_interrupted_on_startup(self) -> list[int]:
        """Call once when the service starts: every sweep left in a live state (``queued``,
        ``running``, ``paused``: rig.protocol.states) by a stopped process becomes ``interrupted``,
        and its ``running`` points ``incomplete``; each with the reason.

        Returns the ids of the sweeps marked. Stored runs and metrics are kept as they are.
        """
        with self._write("mark interrupted sweeps") as conn:
            now = utc_now()
            live = states.LIVE_SWEEP_STATES
            rows = conn.execute(
                f"SELECT id, state FROM sweeps WHERE state IN ({', '.join('?' * len(live))}) ORDER BY id", live
            ).fetchall()
            for sweep_id, previous in rows:
                reason = f"the service stopped while the sweep was {previous}"
                conn.execute(
                    "UPDATE sweeps SET state = 'interrupted', state_reason = ?, updated_at = ? WHERE id = ?",
                    (reason, now, sweep_id),
                )
                self._event(
                    conn, sweep_id, LogKind.sweep_state, {"state": "interrupted", "previous": previous, "reason": reason}, now
                )
                points = conn.execute(
                    "SELECT id, idx FROM points WHERE sweep_id = ? AND state = 'running' ORDER BY idx", (sweep_id,)
                ).fetchall()
                for point_id, idx in points:
                    have = [v for (v,) in conn.execute(
                        "SELECT valves FROM runs WHERE point_id = ? ORDER BY valves DESC", (point_id,)
                    )]
                    preason = f"interrupted by a service stop; runs stored: {', '.join(have) or 'none'}"
                    conn.execute(
                        "UPDATE points SET state = 'incomplete', state_reason = ?, updated_at = ? WHERE id = ?",
                        (preason, now, point_id),
                    )
                    self._event(
                        conn,
                        sweep_id,
                        LogKind.point_state,
                        {"point_id": point_id, "index": idx, "state": "incomplete", "previous": "running",
                         "reason": preason},
                        now,
                    )
            return [int(r[0]) for r in rows]

    # ------------------------------------------------------------ points

    def add_point(self, sweep_id: int, index: int, frequency_hz: float, command_pct: float) -> int:
        """A point of the sweep in state ``pending``; ``index`` is unique within the sweep, and so is
        (frequency, command)."""
        return self.add_points(sweep_id, [(frequency_hz, command_pct)], start_index=index)[0]

    def add_points(self, sweep_id: int, points: Iterable[tuple[float, float]], start_index: int = 0) -> list[int]:
        """Points (frequency_hz, command_pct) with indices from ``start_index``, in one transaction."""
        start_index = int(start_index)
        if start_index < 0:
            raise ValueError(f"point index {start_index} must be >= 0")
        rows = []
        for f_in, c_in in points:
            f = _finite(f_in, "frequency")
            if f <= 0:
                raise ValueError(f"frequency {f_in!r} Hz must be positive")
            rows.append((f, _command(c_in, "command")))
        if not rows:
            return []
        last = start_index + len(rows) - 1
        op = f"add point {start_index} to sweep {sweep_id}" if len(rows) == 1 else (
            f"add points {start_index}–{last} to sweep {sweep_id}"
        )
        with self._write(op) as conn:
            self._one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            taken = {idx: (f, c) for idx, f, c in conn.execute(
                "SELECT idx, frequency_hz, command_pct FROM points WHERE sweep_id = ?", (sweep_id,)
            )}
            by_key = {fc: idx for idx, fc in taken.items()}
            now, ids = utc_now(), []
            for index, (f, c) in enumerate(rows, start_index):
                if index in taken:
                    raise StoreError(self.path, op, f"sweep {sweep_id} already has a point {index}")
                if (f, c) in by_key:
                    # A sweep folder holds one single and one dual run per (f, c):
                    # a repeated point could not be exported.
                    raise StoreError(
                        self.path, op, f"sweep {sweep_id} already has point {by_key[(f, c)]} at f = {f:g} Hz, c = {c:g} %"
                    )
                ids.append(self._insert_point(conn, sweep_id, index, f, c, now))
                taken[index] = (f, c)
                by_key[(f, c)] = index
            return ids

    @staticmethod
    def _insert_point(conn, sweep_id, index, f, c, now) -> int:
        cur = conn.execute(
            "INSERT INTO points (sweep_id, idx, frequency_hz, command_pct, created_at, updated_at)"
            " VALUES (?, ?, ?, ?, ?, ?)",
            (sweep_id, index, f, c, now, now),
        )
        return int(cur.lastrowid)

    def set_point_state(self, point_id: int, state: str, reason: str | None = None) -> None:
        """Move a point to ``state`` (logged as a ``point_state`` event). ``failed`` and
        ``incomplete`` need a reason."""
        if state not in POINT_STATES:
            raise ValueError(f"point state {state!r} is not one of {', '.join(POINT_STATES)}")
        if state in states.POINT_REASON_REQUIRED and not (reason and str(reason).strip()):
            raise ValueError(f"a point that is {state} needs a reason")
        op = f"set point {point_id} state to {state}"
        with self._write(op) as conn:
            sweep_id, idx, previous = self._one(
                conn, "SELECT sweep_id, idx, state FROM points WHERE id = ?", (point_id,), op, f"point {point_id}"
            )
            if not states.point_may_go(previous, state):
                raise StoreError(self.path, op, _refused("point", point_id, previous, state, states.POINT_TRANSITIONS))
            now = utc_now()
            conn.execute(
                "UPDATE points SET state = ?, state_reason = ?, updated_at = ? WHERE id = ?",
                (state, reason, now, point_id),
            )
            self._event(
                conn,
                sweep_id,
                LogKind.point_state,
                {"point_id": point_id, "index": idx, "state": state, "previous": previous, "reason": reason},
                now,
            )

    # ------------------------------------------------------------ runs

    def add_run(
        self,
        point_id: int,
        valves: str,
        record: ExportRecord,
        file_name: str,
        table_counts: np.ndarray | None = None,
        *,
        periods: int = DEFAULT_PERIODS,
    ) -> int:
        """Store one run's record (samples compressed, lossless) and optionally the PLC table.

        A point has at most one ``single`` and one ``dual`` run, and file names
        are unique within a sweep (ignoring case), so the sweep exports to one folder.
        """
        row = self._run_row(valves, record, file_name, table_counts, periods)
        op = f"add {valves} run to point {point_id}"
        with self._write(op) as conn:
            (sweep_id,) = self._one(conn, "SELECT sweep_id FROM points WHERE id = ?", (point_id,), op, f"point {point_id}")
            return self._insert_run(conn, op, sweep_id, point_id, row)

    @staticmethod
    def _run_row(valves, record: ExportRecord, file_name, table_counts, periods) -> dict:
        if valves not in VALVES:
            raise ValueError(f"valves {valves!r} is not one of {', '.join(VALVES)}")
        check_file_name(file_name)
        if not isinstance(record, ExportRecord):
            raise ValueError(f"record must be an ExportRecord, got {type(record).__name__}")
        if record.quantity not in QUANTITIES:
            raise ValueError(f"quantity {record.quantity!r} is not one of {', '.join(QUANTITIES)}")
        rate = _finite(record.sample_rate_hz, "sample rate")
        if rate <= 0:
            raise ValueError(f"sample rate {record.sample_rate_hz!r} Hz must be positive")
        if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) or periods <= SETTLING_PERIODS:
            raise ValueError(
                f"periods {periods!r} must be a whole number above the {SETTLING_PERIODS} settling periods"
            )
        samples = _samples(record.values, f"run {file_name}")
        table_blob = None
        if table_counts is not None:
            table = np.asarray(table_counts)
            if table.dtype == object:
                raise ValueError(f"run {file_name}: the command table must be a numeric array")
            table_blob = encode_array(table)
        return {
            "valves": valves,
            "file_name": file_name,
            "quantity": record.quantity,
            "unit": str(record.unit),
            "sample_rate_hz": rate,
            "trigger_delay_s": _finite(record.trigger_delay_s, "trigger delay"),
            "metadata_json": _dumps(dict(record.metadata), "record metadata"),
            "source": str(record.source),
            "n_samples": int(samples.size),
            "samples": encode_array(samples),
            "samples_sha256": _sha256(samples),
            "table_counts": table_blob,
            "periods": int(periods),
        }

    def _insert_run(self, conn, op: str, sweep_id: int, point_id: int, row: dict) -> int:
        if conn.execute("SELECT 1 FROM runs WHERE point_id = ? AND valves = ?", (point_id, row["valves"])).fetchone():
            raise StoreError(self.path, op, f"point {point_id} already has a {row['valves']} run")
        name = row["file_name"].casefold()
        for (other,) in conn.execute(
            "SELECT r.file_name FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ?", (sweep_id,)
        ):
            if other.casefold() == name:
                raise StoreError(self.path, op, f"sweep {sweep_id} already has a run file named {other!r}")
        cols = list(row) + ["point_id", "created_at"]
        cur = conn.execute(
            f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
            (*row.values(), point_id, utc_now()),
        )
        return int(cur.lastrowid)

    def get_run_record(self, run_id: int) -> ExportRecord:
        """The stored record, samples bit-for-bit as given (as float64); checksum verified."""
        op = f"read run {run_id}"
        with self._read(op) as conn:
            row = self._one(
                conn,
                "SELECT quantity, unit, sample_rate_hz, trigger_delay_s, metadata_json, source, n_samples,"
                " samples, samples_sha256 FROM runs WHERE id = ?",
                (run_id,),
                op,
                f"run {run_id}",
            )
        return self._record(run_id, *row)

    def _record(self, run_id, quantity, unit, rate, delay, meta_json, source, n, blob, sha) -> ExportRecord:
        op = f"read run {run_id}"
        try:
            values = decode_array(blob)
        except (zlib.error, ValueError, OSError) as err:
            raise StoreError(self.path, op, f"the stored samples are damaged ({err})") from None
        if values.dtype != np.float64 or values.shape != (n,) or _sha256(values) != sha:
            raise StoreError(self.path, op, "the stored samples are damaged (size or checksum mismatch)")
        return ExportRecord(
            quantity=quantity,
            unit=unit,
            sample_rate_hz=rate,
            values=values,
            trigger_delay_s=delay,
            metadata=json.loads(meta_json),
            source=source,
        )

    def get_run_table(self, run_id: int) -> np.ndarray | None:
        """The PLC command table stored with the run (dtype and shape as given), or None."""
        op = f"read run {run_id} command table"
        with self._read(op) as conn:
            (blob,) = self._one(conn, "SELECT table_counts FROM runs WHERE id = ?", (run_id,), op, f"run {run_id}")
        if blob is None:
            return None
        try:
            return decode_array(blob)
        except (zlib.error, ValueError, OSError) as err:
            raise StoreError(self.path, op, f"the stored command table is damaged ({err})") from None

    # ------------------------------------------------------------ metrics and events

    def set_point_target(self, point_id: int, target: dict) -> None:
        """A target-amplitude sweep's record of this point (rig.sweep.targets): its target, and once
        measured what it achieved. Replaces the previous record."""
        t = _dumps(target, "point target")
        op = f"set the target of point {point_id}"
        with self._write(op) as conn:
            self._one(conn, "SELECT 1 FROM points WHERE id = ?", (point_id,), op, f"point {point_id}")
            conn.execute("UPDATE points SET target_json = ?, updated_at = ? WHERE id = ?", (t, utc_now(), point_id))

    def set_metrics(self, point_id: int, kind: str, summary: dict, curves: dict) -> None:
        """Store (or replace) a point's measured or simulated metrics, e.g.
        ``PointMetrics.summary()`` and ``.curves()``."""
        if kind not in METRIC_KINDS:
            raise ValueError(f"metrics kind {kind!r} is not one of {', '.join(METRIC_KINDS)}")
        s, c = _dumps(summary, "metrics summary"), _dumps(curves, "metrics curves")
        op = f"set {kind} metrics of point {point_id}"
        with self._write(op) as conn:
            self._one(conn, "SELECT 1 FROM points WHERE id = ?", (point_id,), op, f"point {point_id}")
            conn.execute(
                "INSERT INTO metrics (point_id, kind, summary_json, curves_json, updated_at) VALUES (?, ?, ?, ?, ?)"
                " ON CONFLICT (point_id, kind) DO UPDATE SET summary_json = excluded.summary_json,"
                " curves_json = excluded.curves_json, updated_at = excluded.updated_at",
                (point_id, kind, s, c, utc_now()),
            )

    def log_event(self, sweep_id: int, kind: str, payload: dict) -> int:
        """Append an event to the sweep's log; returns its id (ids only increase)."""
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"event kind {kind!r} must be a non-empty string")
        _dumps(payload, "event payload")  # refuse a bad payload before taking the write lock
        op = f"log {kind} event of sweep {sweep_id}"
        with self._write(op) as conn:
            self._one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            return self._event(conn, sweep_id, kind, payload, utc_now())

    def events(self, sweep_id: int, after_id: int = 0, limit: int | None = None) -> list[dict]:
        """The sweep's events with id > ``after_id``, oldest first."""
        op = f"read events of sweep {sweep_id}"
        with self._read(op) as conn:
            self._one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            rows = conn.execute(
                "SELECT id, ts, kind, payload_json FROM events WHERE sweep_id = ? AND id > ? ORDER BY id LIMIT ?",
                (sweep_id, int(after_id), -1 if limit is None else int(limit)),
            ).fetchall()
        return [
            {"id": i, "sweep_id": sweep_id, "ts": ts, "kind": k, "payload": json.loads(p)} for i, ts, k, p in rows
        ]

    def last_event(self, sweep_id: int, kind: str) -> dict | None:
        """The sweep's latest event of ``kind`` (e.g. its latest diagnosis), or None."""
        op = f"read the last {kind} event of sweep {sweep_id}"
        with self._read(op) as conn:
            row = conn.execute(
                "SELECT id, ts, payload_json FROM events WHERE sweep_id = ? AND kind = ? ORDER BY id DESC LIMIT 1",
                (sweep_id, kind),
            ).fetchone()
        if row is None:
            return None
        return {"id": row[0], "sweep_id": sweep_id, "ts": row[1], "kind": kind, "payload": json.loads(row[2])}

    # ------------------------------------------------------------ the live event log

    def append_stream(self, kind: str, sweep_id: int | None, payload: dict) -> tuple[int, float]:
        """Append a published event to the live log; returns its id and time (ids only increase)."""
        text = _dumps(payload, "event payload")
        ts = time.time()
        with self._write(f"log the live {kind} event") as conn:
            cur = conn.execute("INSERT INTO stream (ts, kind, sweep_id, payload_json) VALUES (?, ?, ?, ?)",
                               (ts, kind, sweep_id, text))
            ev_id = int(cur.lastrowid)
            if ev_id % STREAM_PRUNE_EVERY == 0:  # the retention (docs/store.md), in the same transaction
                conn.execute("DELETE FROM stream WHERE id <= ? OR ts < ?",
                             (ev_id - STREAM_KEEP_EVENTS, ts - STREAM_KEEP_S))
            return ev_id, ts

    def stream_after(self, after_id: int = 0, limit: int = 1000) -> list[tuple[int, float, str, dict]]:
        """The live events with id > ``after_id``, oldest first: (id, ts, kind, payload)."""
        with self._read("read the live event log") as conn:
            rows = conn.execute("SELECT id, ts, kind, payload_json FROM stream WHERE id > ? ORDER BY id LIMIT ?",
                                (int(after_id), int(limit))).fetchall()
        return [(i, ts, k, json.loads(p)) for i, ts, k, p in rows]

    def stream_last_id(self) -> int:
        with self._read("read the live event log") as conn:
            return int(conn.execute("SELECT ifnull(max(id), 0) FROM stream").fetchone()[0])

    # ------------------------------------------------------------ queries

    _SWEEP_COLS = (
        "id, label, state, state_reason, software_version, created_at, started_at, finished_at, updated_at"
    )

    def get_sweep(self, sweep_id: int, curves: bool = True) -> dict:
        """The sweep with its snapshots, points (index order), their runs (without samples) and metrics."""
        op = f"read sweep {sweep_id}"
        with self._read(op) as conn:
            sweep, by_id = self._sweep_and_points(conn, sweep_id, op)
            runs = conn.execute(
                "SELECT r.id, r.point_id, r.valves, r.file_name, r.quantity, r.unit, r.sample_rate_hz,"
                " r.trigger_delay_s, r.n_samples, r.periods, r.table_counts IS NOT NULL, r.created_at"
                " FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ? ORDER BY r.id",
                (sweep_id,),
            ).fetchall()
            metrics = conn.execute(
                f"SELECT m.point_id, m.kind, m.summary_json, {'m.curves_json' if curves else 'NULL'}, m.updated_at"
                " FROM metrics m JOIN points p ON p.id = m.point_id WHERE p.sweep_id = ?",
                (sweep_id,),
            ).fetchall()
        for rid, pid, valves, name, q, unit, rate, delay, n, periods, has_table, created in runs:
            by_id[pid]["runs"].append({
                "id": rid, "valves": valves, "file_name": name, "quantity": q, "unit": unit,
                "sample_rate_hz": rate, "trigger_delay_s": delay, "n_samples": n, "periods": periods,
                "has_table": bool(has_table), "created_at": created,
            })
        for pid, kind, s, c, updated in metrics:
            m = {"summary": json.loads(s), "updated_at": updated}
            if curves:
                m["curves"] = json.loads(c)
            by_id[pid]["metrics"][kind] = m
        sweep["points"] = list(by_id.values())
        return sweep

    def _sweep_and_points(self, conn, sweep_id: int, op: str) -> tuple[dict, dict[int, dict]]:
        """The sweep's row as a dict and its points by id (index order; runs and metrics empty)."""
        row = self._one(
            conn,
            f"SELECT {self._SWEEP_COLS}, request_json, config_json, plc_identity_json FROM sweeps WHERE id = ?",
            (sweep_id,), op, f"sweep {sweep_id}",
        )
        points = conn.execute(
            "SELECT id, idx, frequency_hz, command_pct, state, state_reason, created_at, updated_at, target_json"
            " FROM points WHERE sweep_id = ? ORDER BY idx",
            (sweep_id,),
        ).fetchall()
        sweep = self._sweep_dict(row[:9])
        sweep["request"], sweep["config"], sweep["plc_identity"] = (json.loads(x) for x in row[9:])
        by_id = {}
        for pid, idx, f, c, state, reason, created, updated, target in points:
            by_id[pid] = {
                "id": pid, "index": idx, "frequency_hz": f, "command_pct": c, "state": state, "reason": reason,
                "created_at": created, "updated_at": updated, "runs": [], "metrics": {},
                "target": None if target is None else json.loads(target),
            }
        return sweep, by_id

    def sweep_outline(self, sweep_id: int) -> dict:
        """What the sweep resource shows (rig.sweep.views.sweep_view), read lean: get_sweep's dict
        with each run's columns up to ``n_samples`` only and each metric's ``summary`` only. The
        columns after a large BLOB in a row (a run's ``created_at`` and ``periods`` after its
        samples, a metric's ``updated_at`` after its curves) cost a walk over the BLOB's overflow
        pages each, and the API rebuilds this after every commit of a live sweep."""
        op = f"read sweep {sweep_id}"
        with self._read(op) as conn:
            sweep, by_id = self._sweep_and_points(conn, sweep_id, op)
            runs = conn.execute(
                "SELECT r.id, r.point_id, r.valves, r.file_name, r.quantity, r.unit, r.sample_rate_hz,"
                " r.trigger_delay_s, r.n_samples"
                " FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ? ORDER BY r.id",
                (sweep_id,),
            ).fetchall()
            metrics = conn.execute(
                "SELECT m.point_id, m.kind, m.summary_json FROM metrics m JOIN points p ON p.id = m.point_id"
                " WHERE p.sweep_id = ?",
                (sweep_id,),
            ).fetchall()
        for rid, pid, valves, name, q, unit, rate, delay, n in runs:
            by_id[pid]["runs"].append({"id": rid, "valves": valves, "file_name": name, "quantity": q, "unit": unit,
                                       "sample_rate_hz": rate, "trigger_delay_s": delay, "n_samples": n})
        for pid, kind, summary in metrics:
            by_id[pid]["metrics"][kind] = {"summary": json.loads(summary)}
        sweep["points"] = list(by_id.values())
        return sweep

    @staticmethod
    def _sweep_dict(row) -> dict:
        keys = ("id", "label", "state", "reason", "software_version", "created_at", "started_at", "finished_at",
                "updated_at")
        return dict(zip(keys, row))

    def list_sweeps(self) -> list[dict]:
        """Every sweep, newest first, with its point counts per state (``points``: {state: n})."""
        with self._read("list sweeps") as conn:
            rows = conn.execute(f"SELECT {self._SWEEP_COLS} FROM sweeps ORDER BY id DESC").fetchall()
            counts = conn.execute("SELECT sweep_id, state, count(*) FROM points GROUP BY sweep_id, state").fetchall()
        out = [self._sweep_dict(r) for r in rows]
        per: dict[int, dict[str, int]] = {}
        for sid, state, n in counts:
            per.setdefault(sid, {})[state] = n
        for s in out:
            s["points"] = per.get(s["id"], {})
        return out

    def data_version(self) -> int:
        """SQLite's ``PRAGMA data_version`` of this connection: it changes whenever another
        connection (the rig process's writer) has committed since the last call, and costs no
        read of any table. A reader uses it as the cheap check before ``sweep_version``."""
        with self._lock:
            conn = self._connection("read the data version")
            try:
                return int(conn.execute("PRAGMA data_version").fetchone()[0])
            except sqlite3.Error as err:
                raise _wrap(self.path, "read the data version", err, wrote=False) from err

    def sweep_version(self, sweep_id: int) -> str:
        """A short text that changes whenever anything stored for the sweep changes: its row,
        a point's state, a run, a metric or an event (every write touches one of these). Readers
        use it as a cache key and ETag; it costs a few index lookups, not a read of the sweep."""
        op = f"read version of sweep {sweep_id}"
        with self._read(op) as conn:
            row = self._one(
                conn,
                "SELECT s.updated_at,"
                " (SELECT count(*) || '/' || ifnull(max(updated_at), '') FROM points WHERE sweep_id = s.id),"
                " (SELECT count(*) FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = s.id),"
                " (SELECT max(m.updated_at) FROM metrics m JOIN points p ON p.id = m.point_id WHERE p.sweep_id = s.id),"
                " (SELECT max(id) FROM events WHERE sweep_id = s.id)"
                " FROM sweeps s WHERE s.id = ?",
                (sweep_id,), op, f"sweep {sweep_id}",
            )
        return "|".join(str(x) for x in row)

    def point_version(self, sweep_id: int, index: int) -> str:
        """What ``sweep_version`` is for a sweep, for one point: it changes whenever the point's
        row, its runs or its metrics change (not with the rest of the sweep, its events included)."""
        op = f"read version of point {index} of sweep {sweep_id}"
        with self._read(op) as conn:
            self._one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            row = self._one(
                conn,
                "SELECT p.updated_at,"
                " (SELECT count(*) || '/' || ifnull(max(id), '') FROM runs WHERE point_id = p.id),"
                " (SELECT count(*) || '/' || ifnull(max(updated_at), '') FROM metrics WHERE point_id = p.id)"
                " FROM points p WHERE p.sweep_id = ? AND p.idx = ?",
                (sweep_id, int(index)), op, f"point {index} in sweep {sweep_id}",
            )
        return "|".join(str(x) for x in row)

    def get_point(self, sweep_id: int, index: int) -> dict:
        """One point of the sweep with its runs (without samples) and its metrics with curves."""
        op = f"read point {index} of sweep {sweep_id}"
        with self._read(op) as conn:
            self._one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            pid, idx, f, c, state, reason, created, updated = self._one(
                conn,
                "SELECT id, idx, frequency_hz, command_pct, state, state_reason, created_at, updated_at"
                " FROM points WHERE sweep_id = ? AND idx = ?",
                (sweep_id, int(index)), op, f"point {index} in sweep {sweep_id}",
            )
            runs = conn.execute(
                "SELECT id, valves, file_name, quantity, unit, sample_rate_hz, trigger_delay_s, n_samples, periods,"
                " table_counts IS NOT NULL, created_at FROM runs WHERE point_id = ? ORDER BY id", (pid,),
            ).fetchall()
            metrics = conn.execute(
                "SELECT kind, summary_json, curves_json, updated_at FROM metrics WHERE point_id = ?", (pid,)
            ).fetchall()
        return {
            "id": pid, "index": idx, "frequency_hz": f, "command_pct": c, "state": state, "reason": reason,
            "created_at": created, "updated_at": updated,
            "runs": [{"id": rid, "valves": v, "file_name": name, "quantity": q, "unit": unit, "sample_rate_hz": rate,
                      "trigger_delay_s": delay, "n_samples": n, "periods": periods, "has_table": bool(ht),
                      "created_at": rc} for rid, v, name, q, unit, rate, delay, n, periods, ht, rc in runs],
            "metrics": {kind: {"summary": json.loads(sj), "curves": json.loads(cj), "updated_at": mu}
                        for kind, sj, cj, mu in metrics},
        }

    # ------------------------------------------------------------ sweep folders (export / import)

    def sweep_runs(self, sweep_id: int) -> list[SweepRun]:
        """Every run of the sweep as a sweep-folder row, in point order (single before dual)."""
        op = f"read runs of sweep {sweep_id}"
        with self._read(op) as conn:
            self._one(conn, "SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,), op, f"sweep {sweep_id}")
            rows = conn.execute(
                "SELECT r.id, r.file_name, p.frequency_hz, p.command_pct, r.valves, r.periods,"
                " r.quantity, r.unit, r.sample_rate_hz, r.trigger_delay_s, r.metadata_json, r.source,"
                " r.n_samples, r.samples, r.samples_sha256"
                " FROM runs r JOIN points p ON p.id = r.point_id WHERE p.sweep_id = ?"
                " ORDER BY p.idx, CASE r.valves WHEN 'single' THEN 0 ELSE 1 END",
                (sweep_id,),
            ).fetchall()
        return [
            SweepRun(name, f, c, valves, periods, self._record(rid, *rest))
            for rid, name, f, c, valves, periods, *rest in rows
        ]

    def import_sweep(
        self,
        label: str,
        runs: Iterable[SweepRun],
        *,
        request: dict,
        config: dict,
        software_version: str,
        plc_identity: dict | None = None,
    ) -> int:
        """Create a finished (``done``) sweep from sweep-folder runs, in one transaction.

        Runs with the same (frequency, command) form a point, in order of first
        appearance. A point with both runs is ``done``; one with a single run is
        ``incomplete`` with the missing run as reason. Either the whole sweep
        is stored or nothing is.
        """
        runs = list(runs)
        if not runs:
            raise ValueError("a sweep folder with no runs cannot be imported")
        sweep_row = (
            str(label), _dumps(request, "request"), _dumps(config, "config"), str(software_version),
            _dumps(plc_identity or {}, "PLC identity"),
        )
        points: dict[tuple[float, float], dict[str, dict]] = {}  # (f, c) -> valves -> run row
        for i, run in enumerate(runs):
            if not isinstance(run, SweepRun) or run.record is None:
                raise ValueError(f"run {i} must be a SweepRun with its record, got {type(run).__name__}")
            f = _finite(run.frequency_hz, f"run {run.file}: frequency")
            if f <= 0:
                raise ValueError(f"run {run.file}: frequency {run.frequency_hz!r} Hz must be positive")
            key = (f, _command(run.command_pct, f"run {run.file}: command"))
            periods = DEFAULT_PERIODS if run.periods is None else run.periods
            row = self._run_row(run.valves, run.record, run.file, None, periods)
            point = points.setdefault(key, {})
            if run.valves in point:
                raise ValueError(
                    f"run {run.file}: a second {run.valves} run for f = {key[0]:g} Hz, c = {key[1]:g} % "
                    f"(the first is {point[run.valves]['file_name']})"
                )
            point[run.valves] = row
        op = f"import sweep {label!r}"
        with self._write(op) as conn:
            sweep_id = self._insert_sweep(conn, *sweep_row, state="done")
            now = utc_now()
            for index, (key, by_valves) in enumerate(points.items()):
                point_id = self._insert_point(conn, sweep_id, index, *key, now)
                for row in by_valves.values():
                    self._insert_run(conn, op, sweep_id, point_id, row)
                missing = [v for v in VALVES if v not in by_valves]
                state, reason = ("done", None) if not missing else ("incomplete", f"no {missing[0]} run")
                conn.execute(
                    "UPDATE points SET state = ?, state_reason = ? WHERE id = ?", (state, reason, point_id)
                )
            conn.execute(
                "UPDATE sweeps SET started_at = ?, finished_at = ?, updated_at = ? WHERE id = ?",
                (now, now, now, sweep_id),
            )
            self._event(conn, sweep_id, LogKind.imported, {"runs": len(runs), "points": len(points)}, now)
            return sweep_id

    # ------------------------------------------------------------ checks

    def integrity_problems(self, samples: bool = False) -> list[str]:
        """What is wrong with the file: SQLite's integrity and foreign-key checks and,
        with ``samples``, every run's sample checksum. Empty when all is well."""
        with self._read("check integrity") as conn:
            problems = [r[0] for r in conn.execute("PRAGMA integrity_check") if r[0] != "ok"]
            problems += [
                f"row {rowid} of {table} refers to a missing row of {parent}"
                for table, rowid, parent, _ in conn.execute("PRAGMA foreign_key_check")
            ]
            ids = [r[0] for r in conn.execute("SELECT id FROM runs ORDER BY id")] if samples else []
        for run_id in ids:
            try:
                self.get_run_record(run_id)
            except StoreError as err:
                problems.append(f"run {run_id}: {err.detail}")
        return problems

    def latest_commissioning(self) -> dict:
        """The rig's latest commissioning record in short (rig.store.commissioning), for a starting sweep."""
        from rig.store.commissioning import latest_commissioning

        return latest_commissioning(self)

    def integrity_check(self, samples: bool = False) -> bool:
        """True when ``integrity_problems(samples)`` finds nothing."""
        return not self.integrity_problems(samples)
