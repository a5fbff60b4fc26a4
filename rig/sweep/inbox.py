"""Match VIBXPERT exports arriving in the export folder to the runs that caused them.

The PLC stamps every accepted run with a run id, and the VIBXPERT export of
that run carries it as ``Measurement ID``. The inbox watches the folder (via
rig.vibxpert.watcher, so bad files are quarantined, never lost) and lets the
sweep runner wait for one id with a timeout.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from collections.abc import Callable
from pathlib import Path

from rig.errors import RigError
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.watcher import ExportWatcher, Quarantined


class ExportTimeout(RigError):
    """The export file of a run did not arrive in time."""


class ExportRejected(RigError):
    """The export file of a run arrived but could not be parsed (it is in quarantine)."""


@dataclass(frozen=True)
class Arrival:
    path: Path
    record: ExportRecord


_ID_IN_NAME = re.compile(r"(\d+)")


def _measurement_id(record: ExportRecord) -> int | None:
    for key, value in record.metadata.items():
        if key.strip().lower() == "measurement id":
            try:
                return int(str(value).strip())
            except ValueError:
                return None
    return None


class ExportInbox:
    def __init__(self, folder: str | Path, poll_interval_s: float = 0.05, settle_s: float = 0.1):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._cond = threading.Condition()
        self._arrived: dict[int, Arrival] = {}
        self._rejected: dict[int, Quarantined] = {}
        self.last_file: str | None = None
        self.last_file_at: float | None = None
        self.quarantined = 0
        self._watcher = ExportWatcher(
            self.folder,
            self._on_file,
            poll_interval_s=poll_interval_s,
            settle_s=settle_s,
            on_quarantine=self._on_quarantine,
        )

    def start(self) -> "ExportInbox":
        self._watcher.start()
        return self

    def stop(self) -> None:
        self._watcher.stop()

    def _on_file(self, path: Path, record: ExportRecord) -> None:
        mid = _measurement_id(record)
        with self._cond:
            self.last_file, self.last_file_at = path.name, time.time()
            if mid is not None:
                self._arrived[mid] = Arrival(path, record)
            self._cond.notify_all()

    def _on_quarantine(self, q: Quarantined) -> None:
        # A file that does not parse has no readable Measurement ID; the
        # emulator and the collector name files after the run id, so take it
        # from the name when there is exactly one number in it.
        nums = _ID_IN_NAME.findall(q.original.stem)
        with self._cond:
            self.quarantined += 1
            self.last_file, self.last_file_at = q.original.name, time.time()
            if len(nums) == 1:
                self._rejected[int(nums[0])] = q
            self._cond.notify_all()

    def wait_for(self, run_id: int, timeout_s: float, cancelled: threading.Event | None = None,
                 on_wait: Callable[[], None] | None = None) -> Arrival:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if run_id in self._arrived:
                    return self._arrived.pop(run_id)
                if run_id in self._rejected:
                    q = self._rejected.pop(run_id)
                    # never the file's words: a point's reason is served without a token
                    what = q.summary or "does not parse"
                    name = q.original.name
                    shown = name if name.isprintable() else repr(name)
                    where = f" (line {int(q.error.line)})" if q.error.line is not None else ""
                    raise ExportRejected(
                        f"the export of run {run_id} ({shown}) {what} and was moved to "
                        f"{q.path}; what is wrong{where} is written in {q.error_file.name} beside it"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ExportTimeout(
                        f"no export file with Measurement ID {run_id} arrived in {self.folder} within {timeout_s:g} s"
                    )
                if cancelled is not None and cancelled.is_set():
                    raise ExportTimeout(f"waiting for the export of run {run_id} was cancelled")
                if on_wait is not None:
                    self._cond.release()
                    try:
                        on_wait()  # the waiting sweep shows that it is alive (rig.sweep.lease)
                    finally:
                        self._cond.acquire()
                self._cond.wait(min(left, 0.05))

    def state(self) -> dict:
        with self._cond:
            return {
                "path": str(self.folder),
                "exists": self.folder.is_dir(),
                "last_file": self.last_file,
                "last_file_at": self.last_file_at,
                "quarantined": self.quarantined,
            }
