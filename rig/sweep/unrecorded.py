"""Ends of sweeps that the store refused to record (disk full, read-only), kept in a small JSON file
beside the database, so that every API process tells the engineer ``failed`` with the reason
instead of a stale ``running``.

The rig process writes it (atomically: a temporary file, then a rename); the API processes read
it when the store still shows the sweep live. It is not the store, so it can be written when the
store cannot; after a restart with a writable store, ``mark_interrupted_on_startup`` settles the
sweep in the store and the file is cleared.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

log = logging.getLogger(__name__)


def unrecorded_path(database: str | os.PathLike) -> Path:
    return Path(f"{os.fspath(database)}.unrecorded.json")


class UnrecordedEnds:
    """A mapping sweep id -> (state, reason), backed by the file."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._cache: tuple[float, dict[int, tuple[str, str]]] | None = None

    def _read(self) -> dict[int, tuple[str, str]]:
        try:
            mtime = self.path.stat().st_mtime_ns
        except FileNotFoundError:
            return {}
        if self._cache is not None and self._cache[0] == mtime:
            return self._cache[1]
        try:
            raw = json.loads(self.path.read_text())
            data = {int(k): (str(v[0]), str(v[1])) for k, v in raw.items()}
        except (OSError, ValueError, TypeError, IndexError) as err:
            log.error("%s cannot be read (%s); ends the store refused are not shown", self.path, err)
            return {}
        self._cache = (mtime, data)
        return data

    def get(self, sweep_id: int) -> tuple[str, str] | None:
        with self._lock:
            return self._read().get(sweep_id)

    def __setitem__(self, sweep_id: int, value: tuple[str, str]) -> None:
        with self._lock:
            data = dict(self._read())
            data[int(sweep_id)] = (value[0], value[1])
            tmp = self.path.with_name(self.path.name + ".part")
            try:
                tmp.write_text(json.dumps({str(k): list(v) for k, v in data.items()}))
                os.replace(tmp, self.path)
            except OSError as err:  # the disk is full for this file too: the log keeps it
                log.error("could not keep the unrecorded end of sweep %s in %s: %s", sweep_id, self.path, err)
            self._cache = None

    def clear(self) -> None:
        with self._lock:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
            self._cache = None
