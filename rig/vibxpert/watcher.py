"""Watch an export folder: parse each file once it has stopped growing, hand the record on.

Polling (no OS notification API), so it works the same on a local disk, a
network share and in tests. A file is complete when its size and mtime have
not changed for ``settle_s`` seconds over at least two polls. Hidden files
(a leading dot, e.g. the writer's ``.NAME.part``), ``*.part`` files and the
manifest ``sweep.csv`` are not exports and are left alone. A file that does
not parse is moved to ``quarantine/`` with ``NAME.error.txt`` beside it: it is
never deleted and never skipped without trace.

The folder is often a share other users can write to, and the service may run as root:
a file is opened with ``O_NOFOLLOW`` and read from that descriptor only if it is a
regular file with one link, so a symlink or a hard link to another file is refused (quarantined
unread, like a file that does not parse); ``quarantine/`` must be a real directory (not a
symlink) owned by this process's user and writable by nobody else, or nothing is moved there;
the ``.error.txt`` is created new (``O_EXCL``, 0600). What the file held is written only into
that note, never into ``Quarantined.summary``, which is what a point's reason shows.
"""

from __future__ import annotations

import logging
import os
import stat
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from rig.errors import ConfigError
from rig.vibxpert.errors import ExportFormatError
from rig.vibxpert.parser import parse_export
from rig.vibxpert.record import ExportRecord

log = logging.getLogger(__name__)

QUARANTINE = "quarantine"
IGNORED_NAMES = frozenset({"sweep.csv"})


@dataclass(frozen=True)
class Quarantined:
    """Where a bad file went, and why."""

    original: Path
    path: Path
    error_file: Path
    error: ExportFormatError  # may quote the file: for the .error.txt and the log only
    summary: str = ""  # the watcher's own words (no byte of the file): safe to show anyone


@dataclass
class _Seen:
    signature: tuple[int, int]  # (size, mtime_ns)
    since: float  # monotonic time the signature was first seen
    polls: int  # polls with this signature
    done: bool = False


class ExportWatcher:
    """Poll ``folder``; call ``callback(path, record)`` for each complete, valid export.

    ``on_quarantine(Quarantined)`` is told about every bad file;
    ``on_error(path, exception)`` about a callback that raised (the file is
    then left where it is and not retried until it changes). Use
    ``poll_once()`` directly, or ``start()``/``stop()`` (or ``with``) for a
    background thread.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        callback: Callable[[Path, ExportRecord], None],
        *,
        poll_interval_s: float = 0.5,
        settle_s: float = 1.0,
        quarantine_dir: str | os.PathLike | None = None,
        on_quarantine: Callable[[Quarantined], None] | None = None,
        on_error: Callable[[Path, BaseException], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ConfigError(f"{self.folder}: the export folder to watch does not exist")
        if not (poll_interval_s > 0 and settle_s >= 0):
            raise ConfigError(f"watcher: poll interval {poll_interval_s!r} s must be positive, settle time {settle_s!r} s not negative")
        self.callback = callback
        self.poll_interval_s = poll_interval_s
        self.settle_s = settle_s
        self.quarantine_dir = Path(quarantine_dir) if quarantine_dir is not None else self.folder / QUARANTINE
        self.on_quarantine = on_quarantine
        self.on_error = on_error
        self._clock = clock
        self._seen: dict[str, _Seen] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # ---- thread
    def start(self) -> "ExportWatcher":
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"ExportWatcher({self.folder})", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float | None = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> "ExportWatcher":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll_once()
            except Exception:  # the watcher must outlive a bad poll (e.g. the share went away)
                log.exception("polling %s failed", self.folder)
            self._stop.wait(self.poll_interval_s)

    # ---- one poll
    @staticmethod
    def is_candidate(name: str) -> bool:
        """Whether a file name is an export to read (not hidden, not a partial write, not the manifest)."""
        return not name.startswith(".") and not name.endswith(".part") and name not in IGNORED_NAMES

    def poll_once(self) -> list[Path]:
        """Look at the folder once; process files that became complete. Returns the files handled."""
        with self._lock:
            return self._poll()

    def _poll(self) -> list[Path]:
        now = self._clock()
        present: dict[str, tuple[int, int]] = {}
        with os.scandir(self.folder) as it:
            for e in it:
                if not self.is_candidate(e.name):
                    continue
                try:
                    if e.is_dir(follow_symlinks=False):
                        continue  # quarantine/ and other folders
                    st = e.stat(follow_symlinks=False)  # a symlink is seen as itself, and refused when read
                except FileNotFoundError:
                    continue
                present[e.name] = (st.st_size, st.st_mtime_ns)
        for name in list(self._seen):
            if name not in present:
                del self._seen[name]
        handled: list[Path] = []
        for name in sorted(present):
            sig = present[name]
            seen = self._seen.get(name)
            if seen is None or seen.signature != sig:
                self._seen[name] = _Seen(sig, now, 1)
                continue
            seen.polls += 1
            if seen.done or seen.polls < 2 or now - seen.since < self.settle_s:
                continue
            if self._process(self.folder / name, seen):
                handled.append(self.folder / name)
        return handled

    def _process(self, path: Path, seen: _Seen) -> bool:
        try:
            raw, st = _read_plain_file(path)
        except FileNotFoundError:
            return False
        except _Refused as why:
            seen.done = True
            err = ExportFormatError(str(path), None, str(why))
            q = self._quarantine(path, err, f"was refused unread: it {why}")
            log.warning("refused %s: %s", path, why)
            if q is not None and self.on_quarantine is not None:
                self.on_quarantine(q)
            return True
        if (st.st_size, st.st_mtime_ns) != seen.signature or len(raw) != st.st_size:
            seen.signature, seen.since, seen.polls = (st.st_size, st.st_mtime_ns), self._clock(), 1
            return False  # it changed while we read it: still being written
        seen.done = True
        try:
            record = parse_export(raw, source=str(path))
        except ExportFormatError as err:
            q = self._quarantine(path, err, "does not parse")
            log.warning("quarantined %s: %s", path, err)
            if q is not None and self.on_quarantine is not None:
                self.on_quarantine(q)
            return True
        try:
            self.callback(path, record)
        except Exception as exc:
            log.exception("callback failed for %s", path)
            if self.on_error is not None:
                self.on_error(path, exc)
        return True

    def _quarantine_dir(self) -> Path | None:
        """quarantine/, made 0700 when missing; None (and logged) unless it is a real directory that
        this process's user owns and nobody else may write to."""
        qdir = self.quarantine_dir
        try:
            os.mkdir(qdir, 0o700)
        except FileExistsError:
            pass
        except OSError as err:
            log.error("cannot make the quarantine folder %s: %s; the bad file stays where it is", qdir, err.strerror)
            return None
        problem = quarantine_problem(qdir)
        if problem is not None:
            log.error("the quarantine folder %s %s; nothing is moved there (the bad file stays where it is)", qdir, problem)
            return None
        return qdir

    def _quarantine(self, path: Path, err: ExportFormatError, summary: str) -> Quarantined | None:
        qdir = self._quarantine_dir()
        if qdir is None:
            return None
        target = qdir / path.name
        n = 1
        while os.path.lexists(target) or os.path.lexists(target.with_name(target.name + ".error.txt")):
            target = qdir / f"{path.stem}.{n}{path.suffix}"
            n += 1
        error_file = target.with_name(target.name + ".error.txt")
        stamp = datetime.now(timezone.utc).astimezone().isoformat(timespec="seconds")
        text = (f"{err}\n\nfile: {path}\nline: {err.line if err.line is not None else '-'}\n"
                f"problem: {err.message}\nquarantined: {stamp}\n")
        try:  # new, never through a link, readable by this user only (it may quote the file)
            fd = os.open(error_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(path, target)  # moves the name (a refused symlink is moved as the link itself)
        except OSError as exc:
            log.error("could not quarantine %s: %s", path, exc.strerror or exc)
            return None
        self._seen.pop(path.name, None)
        return Quarantined(path, target, error_file, err, summary)


class _Refused(Exception):
    """A name in the export folder that is not a plain file of its own (symlink, hard link, FIFO, ...)."""


def _read_plain_file(path: Path) -> tuple[bytes, os.stat_result]:
    """The bytes of ``path`` and its stat, read through one descriptor opened with O_NOFOLLOW;
    _Refused unless it is a regular file with exactly one link."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as err:
        if isinstance(err, FileNotFoundError):
            raise
        if os.path.islink(path):
            raise _Refused("is a symbolic link; the watcher reads only plain files (a link may point at any file on the disk)") from None
        raise _Refused(f"cannot be opened: {err.strerror or err}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _Refused("is not a regular file")
        if st.st_nlink != 1:
            raise _Refused(f"has {st.st_nlink} hard links; a hard-linked file may be any file on the disk, so it is "
                           "refused like a symlink (export a copy)")
        chunks = []
        while True:
            b = os.read(fd, 1 << 20)
            if not b:
                break
            chunks.append(b)
        return b"".join(chunks), st
    finally:
        os.close(fd)


def quarantine_problem(qdir: Path) -> str | None:
    """None if ``qdir`` is a real directory owned by this process's user that no one else may write to."""
    try:
        st = os.lstat(qdir)
    except OSError as err:
        return f"cannot be checked ({err.strerror or err})"
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
        return f"is owned by uid {st.st_uid}, not by this process's user ({os.geteuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is writable by other users (mode {stat.S_IMODE(st.st_mode):o})"
    return None
