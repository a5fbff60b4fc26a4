"""The store's error type."""

from __future__ import annotations

import os

from rig.errors import RigError


class StoreError(RigError):
    """A store operation failed; the message names the database file and the operation.

    ``path`` is the database file, ``operation`` what was being done (for
    example ``"add run"``). When the cause is an SQLite error, ``sqlite_error``
    holds its name (``"SQLITE_FULL"``, ``"SQLITE_READONLY"``, ...), else None.
    """

    def __init__(self, path: str | os.PathLike[str], operation: str, detail: str, sqlite_error: str | None = None):
        self.path = os.fspath(path)
        self.operation = operation
        self.detail = detail
        self.sqlite_error = sqlite_error
        super().__init__(f"store {self.path}: {operation}: {detail}")


class NotFoundError(StoreError):
    """The sweep, point or run asked for is not in the store."""
