"""One service per store: the process that owns the writable store (the rig process of ``rig serve``
and ``rig demo``) holds an exclusive ``flock`` on ``<database>.writer.lock`` beside the database
for as long as it runs. A second service on the same database is refused at its start, with the
pid of the holder, instead of two runners writing sweeps, points and events into one file.

``flock`` and not a pid file: the kernel releases the lock when its holder dies in any way
(SIGKILL, a power cut of the process), so no stale lock survives a crash; the pid written into
the file is only for the message. Read-only opens (the API workers, the diagnosis worker) never
take it, nor do short writers beside a running service (``rig commission``'s record, ``rig export``).
The file itself stays; removing a lock file while another process may be opening it would let
two holders lock two different files.
"""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from rig.store.errors import StoreError

SUFFIX = ".writer.lock"
# A holder on its way out is given this long: a SIGKILLed service's rig process exits when it sees
# its stdin end, a moment after the service itself, and a restart right after would meet its lock.
EXITING_HOLDER_WAIT_S = 3.0
POLL_S = 0.05


def flock_until(fd: int, deadline: float, poll_s: float) -> bool:
    """An exclusive flock on ``fd``, polled every ``poll_s`` until ``deadline`` (monotonic):
    True once held, False when another process still held it then."""
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)


class StoreInUse(StoreError):
    """Another service holds the database's writer lock."""


def lock_path(database: str | os.PathLike[str]) -> Path:
    return Path(f"{os.fspath(database)}{SUFFIX}")


class WriterLock:
    """The writer lock of ``database``, held from ``acquire()`` until ``release()`` or this process ends."""

    def __init__(self, database: str | os.PathLike[str]):
        self.database = Path(database)
        self.path = lock_path(database)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, wait_s: float = 0.0) -> "WriterLock":
        """Take the lock, polling for up to ``wait_s``, or raise ``StoreInUse`` naming the database
        and the holder's pid."""
        if self._fd is not None:
            return self
        try:
            # O_CLOEXEC: a program this process starts does not hold the lock after it
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as err:
            raise StoreError(self.database, "take the writer lock",
                             f"cannot open {self.path}: {err.strerror or err}") from None
        try:
            if not flock_until(fd, time.monotonic() + wait_s, POLL_S):
                raise BlockingIOError
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"pid {holder}" if holder is not None else "a process whose pid is not known"
            raise StoreInUse(self.database, "open for writing",
                             f"the database is in use by another rig service ({who}, holding {self.path}); "
                             "stop that one, or give this one another database (--db, --data)") from None
        except OSError as err:
            os.close(fd)
            raise StoreError(self.database, "take the writer lock", f"{self.path}: {err.strerror or err}") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass  # the pid is only for a second service's message
        self._fd = fd
        return self

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)  # closing the last descriptor of the open file releases the flock

    def __enter__(self) -> "WriterLock":
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def check_free(database: str | os.PathLike[str], wait_s: float = EXITING_HOLDER_WAIT_S) -> None:
    """Raise ``StoreInUse`` if a service holds ``database`` now (taken and given back at once): for a
    command to say so before it starts anything. A folder that does not exist yet holds no service."""
    if not Path(database).parent.is_dir():
        return
    WriterLock(database).acquire(wait_s).release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", errors="replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None
