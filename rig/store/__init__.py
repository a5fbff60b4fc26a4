"""Persistence of sweeps: an embedded SQLite store (docs/store.md)."""

from rig.protocol.states import TERMINAL_SWEEP_STATES
from rig.store.errors import NotFoundError, StoreError
from rig.store.schema import POINT_STATES, SCHEMA_VERSION, SWEEP_STATES
from rig.store.store import FolderRun, Store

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
