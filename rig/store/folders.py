"""Stored sweeps <-> sweep folders (spec measurements.md), through rig.vibxpert.sweep_folder.

``export_sweep`` writes a stored sweep as a folder; ``import_folder`` stores a
folder as a new sweep. The store keeps every sample as float64, the folder
prints 17 significant digits, so a float64 value survives the text exactly;
the file unit's scale factor (e.g. m/s² -> g) may change the last bit.
"""

from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path
from typing import Any

from rig import __version__
from rig.errors import RigError
from rig.store.errors import StoreError
from rig.store.store import Store
from rig.vibxpert.sweep_folder import MANIFEST, SweepRun, read_sweep, write_sweep


PRIVATE_DIR = 0o700
PRIVATE_FILE = 0o600


def export_sweep(store: Store, sweep_id: int, folder: str | os.PathLike[str]) -> tuple[Path, list[SweepRun]]:
    """Write sweep ``sweep_id`` as a sweep folder; returns the manifest's path and the runs written.

    ``folder`` must not exist or be empty: an export never overwrites files. The folder is
    0700 and its files 0600, as private as the store they come from.
    It is written under a hidden temporary name next to it and renamed when
    complete, so a failed export leaves no half-written folder.
    """
    folder = Path(folder)
    op = f"export sweep {sweep_id} to {folder}"
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise StoreError(store.path, op, f"{folder} exists and is not an empty folder; nothing was written")
    runs = store.sweep_runs(sweep_id)
    if not runs:
        raise StoreError(store.path, op, f"sweep {sweep_id} has no runs to export")
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = folder.parent / f".{folder.name}.{os.getpid()}.{secrets.token_hex(4)}.part"
        # The store is private (0600), and so is what is exported from it: the folder is 0700 from
        # its creation (nobody else can open a file in it while it is written), each file 0600.
        tmp.mkdir(mode=PRIVATE_DIR)
        os.chmod(tmp, PRIVATE_DIR)  # mkdir's mode passes through the umask; chmod's does not
    except OSError as err:
        raise StoreError(store.path, op, f"cannot create the folder: {err}") from None
    try:
        write_sweep(tmp, runs)
        for f in tmp.iterdir():
            os.chmod(f, PRIVATE_FILE)
        if folder.exists():
            folder.rmdir()  # empty, checked above
        os.replace(tmp, folder)
    except RigError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except (OSError, ValueError) as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise StoreError(store.path, op, f"nothing was written: {err}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder / MANIFEST, runs


def import_folder(
    store: Store,
    folder: str | os.PathLike[str],
    *,
    label: str | None = None,
    config: dict[str, Any] | None = None,
    software_version: str = __version__,
) -> int:
    """Store the sweep folder as a new ``done`` sweep (all of it, or nothing); returns its id.

    The request snapshot records where it came from and which files the
    manifest does not list.
    """
    folder = Path(folder)
    sweep = read_sweep(folder)
    request = {"import_folder": str(folder.resolve()), "unlisted_files": list(sweep.unlisted)}
    return store.import_sweep(
        label or folder.resolve().name,
        sweep.runs,
        request=request,
        config=config or {},
        software_version=software_version,
    )
