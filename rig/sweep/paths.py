"""Folder names from clients, kept inside the configured sweep-folder root.

``resolve_in_root`` turns a name into a folder inside the root; ``check_folder_in_root`` vets
every entry of that folder before anything is read from it. Everything that could leave the
root is refused: ``..``, absolute paths, a symlinked folder or file that resolves outside, and a
regular file with more than one hard link (a hard link is another name for a file that may
live anywhere on the same disk, and unlike a symlink it cannot be told from the original
afterwards; an import error used to quote the first line of such a file). No refusal quotes
file content. Any OS error on the way (a name too long for the file system, a symlink loop,
no permission) is a ``BadPath`` naming the error, not a crash.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from rig.errors import RigError
from rig.protocol.errors import NotFound, PathOutsideRoot

__all__ = ["BadPath", "NotFound", "PathOutsideRoot", "check_folder_in_root", "resolve_in_root"]

NAME_IN_MESSAGE = 80  # a client's name is quoted up to this many characters


class BadPath(RigError, ValueError):
    """A client-given folder name that is no usable path (NUL byte, symlink loop, name too long, ...)."""


def _quoted(name: str) -> str:
    short = name if len(name) <= NAME_IN_MESSAGE else name[:NAME_IN_MESSAGE] + "…"
    text = repr(short)  # escapes control characters and lone surrogates
    return text if len(name) <= NAME_IN_MESSAGE else f"{text} ({len(name)} characters)"


def _os_error(err: OSError) -> str:
    return err.strerror or type(err).__name__


def resolve_in_root(root: str | os.PathLike, name: str) -> Path:
    """The folder ``name`` inside ``root``, resolved (``..``, absolute paths and symlinks), which must stay inside it."""
    root = Path(root).resolve()
    try:
        if any(ord(ch) < 32 for ch in name):
            raise ValueError("it holds a control character")
        candidate = (root / name).resolve()
        os.lstat(candidate)  # a name too long for the file system fails here, not later
    except FileNotFoundError:
        pass  # may still leave the root by name: checked below; missing inside it: NotFound later
    except OSError as err:  # ENAMETOOLONG, ELOOP, EACCES, ...
        raise BadPath(f"path {_quoted(name)} is not a usable folder name: {_os_error(err)}") from None
    except (ValueError, RuntimeError) as err:  # NUL byte, a lone surrogate, a symlink loop
        raise BadPath(f"path {_quoted(name)} is not a usable folder name: {err}") from None
    if candidate != root and root not in candidate.parents:
        raise PathOutsideRoot(f"path {_quoted(name)} leaves the sweep folder root {root}")
    return candidate


def check_folder_in_root(root: str | os.PathLike, folder: Path) -> None:
    """Every entry of ``folder`` must be a plain file or folder whose target is inside ``root``,
    and no regular file may have a second hard link."""
    root = Path(root).resolve()
    try:
        if not stat.S_ISDIR(os.stat(folder).st_mode):
            raise NotFound(f"{_quoted(folder.name)} in {root} is not a folder")
        entries = list(folder.iterdir())
    except FileNotFoundError:
        raise NotFound(f"there is no sweep folder {_quoted(folder.name)} in {root}") from None
    except OSError as err:
        raise BadPath(f"the sweep folder {_quoted(folder.name)} cannot be read: {_os_error(err)}") from None
    for entry in entries:
        where = f"{folder.name}/{entry.name}"
        try:
            target = entry.resolve(strict=True)
            st = os.stat(target)
        except (OSError, RuntimeError) as err:
            why = _os_error(err) if isinstance(err, OSError) else str(err)
            raise BadPath(f"{_quoted(where)} cannot be resolved: {why}") from None
        if root not in target.parents:
            raise PathOutsideRoot(f"{where} links out of the sweep folder root {root}")
        if stat.S_ISREG(st.st_mode) and st.st_nlink > 1:
            raise PathOutsideRoot(f"{where} has {st.st_nlink} hard links; a hard-linked file may be any file "
                                  f"on the disk, so it is refused like a symlink out of the root (copy it instead)")
