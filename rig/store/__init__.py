"""Persistence of sweeps: an embedded SQLite store (docs/store.md)."""

from rig.store.errors import NotFoundError, StoreError
from rig.store.schema import POINT_STATES, SCHEMA_VERSION, SWEEP_STATES
from rig.store.store import TERMINAL_SWEEP_STATES, FolderRun, Store

__all__ = [
    "POINT_STATES",
    "SCHEMA_VERSION",
    "SWEEP_STATES",
    "TERMINAL_SWEEP_STATES",
    "FolderRun",
    "NotFoundError",
    "Store",
    "StoreError",
]
