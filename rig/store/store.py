"""The sweep store: one SQLite file holding every sweep, its runs and their results.

``Store`` is the public entry, a facade over three layers (docs/store.md):

- the connection (rig.store.connection.Database): the file, WAL with ``synchronous=FULL``, one
  transaction per public write, every SQLite failure a ``StoreError`` naming the file and the
  operation; the schema's migrations on a writer's open (rig.store.schema, rig/store/migrations);
- the repositories, each over that connection and returning typed records (rig.store.records):
  ``sweeps`` (rig.store.sweeps), ``points`` (rig.store.points), ``runs`` (rig.store.runs),
  ``events`` and ``stream`` (rig.store.eventlog); model versions and diagnoses
  (rig.store.model_versions) and commissioning records (rig.store.commissioning) are functions over the
  same connection (``store.db``);
- this facade, whose methods keep the names callers have always used.

Thread safety: one connection guarded by a lock; any thread may call any method. Calls block
(each write waits for an fsync), so an asyncio app calls them through ``asyncio.to_thread`` or
an executor.
"""

from __future__ import annotations

import os
import sqlite3
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from numpy.typing import NDArray

from rig.model.table import DEFAULT_PERIODS
from rig.store.connection import Database
from rig.store.errors import StoreError
from rig.store.eventlog import Stream, SweepEvents
from rig.store.points import Points
from rig.store.records import EventRecord, PointRecord, StreamEvent, SweepRecord, SweepSummary
from rig.store.runs import Runs
from rig.store.sweeps import Sweeps
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import SweepRun

# One record type describes a run, in a sweep folder and in the store: the manifest row
# (file, frequency, command, valves, periods) and its export record. ``FolderRun`` is its
# old name here.
FolderRun = SweepRun


class Store:
    """The sweep database at ``path`` (created if missing, migrated on open).

    Opening does not change any sweep's state: the service calls
    ``mark_interrupted_on_startup()`` once when it starts. (Other openers, such
    as ``rig export`` while the service runs, must not.)
    """

    def __init__(self, path: str | os.PathLike[str], *, readonly: bool = False):
        self.db = Database(path, readonly=readonly)
        self.path: Path = self.db.path
        self.readonly = readonly
        self.migrated_from: int | None = self.db.migrated_from
        self.runs = Runs(self.db)
        self.points = Points(self.db)
        self.sweeps = Sweeps(self.db, self.runs)
        self.sweep_events = SweepEvents(self.db)
        self.stream = Stream(self.db)

    # ------------------------------------------------------------ plumbing

    @property
    def _lock(self) -> threading.RLock:
        """The connection's lock: held, no other thread of this process reaches the file."""
        return self.db.lock

    @property
    def _conn(self) -> sqlite3.Connection | None:
        """The raw connection, for tests that break the file on purpose."""
        return self.db.conn

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({os.fspath(self.path)!r}{'' if self.db.conn else ', closed'})"

    def close(self) -> None:
        """Close the connection (idempotent). The last close checkpoints the WAL into the file."""
        self.db.close()

    def data_version(self) -> int:
        """SQLite's ``PRAGMA data_version`` of this connection: it changes whenever another
        connection (the rig process's writer) has committed since the last call, and costs no
        read of any table. A reader uses it as the cheap check before ``sweep_version``."""
        return self.db.data_version()

    # ------------------------------------------------------------ sweeps

    def create_sweep(self, label: str, request: dict[str, Any], config: dict[str, Any], software_version: str,
                     plc_identity: dict[str, Any], *, model_id: int | None = None,
                     confirms_model_id: int | None = None) -> int:
        return self.sweeps.create(label, request, config, software_version, plc_identity, model_id=model_id,
                                  confirms_model_id=confirms_model_id)

    def set_sweep_state(self, sweep_id: int, state: str, reason: str | None = None) -> None:
        self.sweeps.set_state(sweep_id, state, reason)

    def mark_interrupted_on_startup(self) -> list[int]:
        return self.sweeps.mark_interrupted_on_startup()

    def get_sweep(self, sweep_id: int, curves: bool = True) -> SweepRecord:
        return self.sweeps.get(sweep_id, curves)

    def sweep_outline(self, sweep_id: int) -> SweepRecord:
        return self.sweeps.outline(sweep_id)

    def list_sweeps(self) -> list[SweepSummary]:
        return self.sweeps.list()

    def sweep_version(self, sweep_id: int) -> str:
        return self.sweeps.version(sweep_id)

    def import_sweep(self, label: str, runs: Iterable[SweepRun], *, request: dict[str, Any],
                     config: dict[str, Any], software_version: str,
                     plc_identity: dict[str, Any] | None = None) -> int:
        return self.sweeps.import_folder_runs(label, runs, request=request, config=config,
                                              software_version=software_version, plc_identity=plc_identity)

    # ------------------------------------------------------------ points

    def add_point(self, sweep_id: int, index: int, frequency_hz: float, command_pct: float) -> int:
        """A point of the sweep in state ``pending``; ``index`` is unique within the sweep, and so is
        (frequency, command)."""
        return self.points.add(sweep_id, [(frequency_hz, command_pct)], start_index=index)[0]

    def add_points(self, sweep_id: int, points: Iterable[tuple[float, float]], start_index: int = 0) -> list[int]:
        return self.points.add(sweep_id, points, start_index)

    def set_point_state(self, point_id: int, state: str, reason: str | None = None) -> None:
        self.points.set_state(point_id, state, reason)

    def set_point_target(self, point_id: int, target: dict[str, Any]) -> None:
        self.points.set_target(point_id, target)

    def set_metrics(self, point_id: int, kind: str, summary: dict[str, Any], curves: dict[str, Any]) -> None:
        self.points.set_metrics(point_id, kind, summary, curves)

    def get_point(self, sweep_id: int, index: int) -> PointRecord:
        return self.points.get(sweep_id, index)

    def point_version(self, sweep_id: int, index: int) -> str:
        return self.points.version(sweep_id, index)

    # ------------------------------------------------------------ runs

    def add_run(self, point_id: int, valves: str, record: ExportRecord, file_name: str,
                table_counts: NDArray[Any] | None = None, *, periods: int = DEFAULT_PERIODS) -> int:
        return self.runs.add(point_id, valves, record, file_name, table_counts, periods=periods)

    def get_run_record(self, run_id: int) -> ExportRecord:
        return self.runs.record(run_id)

    def get_run_table(self, run_id: int) -> NDArray[Any] | None:
        return self.runs.table(run_id)

    def sweep_runs(self, sweep_id: int) -> list[SweepRun]:
        return self.runs.of_sweep(sweep_id)

    # ------------------------------------------------------------ events

    def log_event(self, sweep_id: int, kind: str, payload: dict[str, Any]) -> int:
        return self.sweep_events.log(sweep_id, kind, payload)

    def events(self, sweep_id: int, after_id: int = 0, limit: int | None = None) -> list[EventRecord]:
        return self.sweep_events.after(sweep_id, after_id, limit)

    def last_event(self, sweep_id: int, kind: str) -> EventRecord | None:
        return self.sweep_events.last(sweep_id, kind)

    def append_stream(self, kind: str, sweep_id: int | None, payload: dict[str, Any]) -> tuple[int, float]:
        return self.stream.append(kind, sweep_id, payload)

    def stream_after(self, after_id: int = 0, limit: int = 1000) -> list[StreamEvent]:
        return self.stream.after(after_id, limit)

    def stream_last_id(self) -> int:
        return self.stream.last_id()

    # ------------------------------------------------------------ checks

    def integrity_problems(self, samples: bool = False) -> list[str]:
        """What is wrong with the file: SQLite's integrity and foreign-key checks and,
        with ``samples``, every run's sample checksum. Empty when all is well."""
        with self.db.read("check integrity") as conn:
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

    def integrity_check(self, samples: bool = False) -> bool:
        """True when ``integrity_problems(samples)`` finds nothing."""
        return not self.integrity_problems(samples)

    def latest_commissioning(self) -> dict[str, Any]:
        """The rig's latest commissioning record in short (rig.store.commissioning), for a starting sweep."""
        from rig.store.commissioning import latest_commissioning

        return latest_commissioning(self)
