"""The kinds of refusal and their HTTP status: one table.

A refusal crosses the channel between the rig process and the API process as a kind
(``rig.protocol.wire.WireError.kind``); the API answers it with the status this table gives. Every
user reads the table, so they cannot disagree:

- the rig process: ``rig.protocol.wire.error_kind`` says which kind an exception is,
- the API process: ``rig.api.app.status_of`` answers a refused call with ``http_status(kind)``,
  and ``rig.protocol.channel.raise_remote`` turns a kind back into an exception of that kind,
- the rig's own e-stop listener (``rig.sweep.estop_http``) answers an unreachable PLC with the
  table's status,
- ``GET /api/protocol`` serves ``catalogue()``.

``NotFound`` and ``PathOutsideRoot`` are here because both processes raise them (the rig
process's folder checks in ``rig.sweep.paths``, the API side again for a refusal that came over
the channel), so the protocol needs no import of either process's package.

``SweepConflict`` (a sweep is already active) is here because the rig process raises it and the
API process's model versions and re-simulation refuse with kinds of it.

``DiagnosisInputError`` is here because both processes need it and the diagnosis package
(which raises it) loads the model: defined once, raised by ``rig.diagnose`` in the diagnosis
process and again by the rig process when the worker's answer says "input".
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum

from rig.errors import RigError


class SweepConflict(RigError):
    """A sweep is already active."""


class NotFound(RigError):
    """No such sweep, point, run, model version or folder (kind ``not_found``)."""


class PathOutsideRoot(RigError):
    """A client-given folder resolves outside the configured sweep root (kind ``outside_root``)."""


class ErrorKind(StrEnum):
    not_found = "not_found"
    outside_root = "outside_root"
    invalid = "invalid"
    conflict = "conflict"
    store = "store"
    unreachable = "unreachable"
    internal = "internal"


# kind -> (HTTP status, what it means): 4xx when the request or the rig's state is the reason,
# 5xx when the server is.
ERRORS: Mapping[ErrorKind, tuple[int, str]] = {
    ErrorKind.not_found: (404, "no such sweep, point, run, model version or folder"),
    ErrorKind.outside_root: (403, "the path lies outside the configured sweep root"),
    # TableError, ConfigError, IngestError, PlcValueError, BadPath, DiagnosisInputError, ...
    ErrorKind.invalid: (422, "the request's values are wrong; the message names the one"),
    # SweepConflict, PlcStopMode, PlcFault, PlcCommandRejected, "a sweep is active", ...
    ErrorKind.conflict: (409, "the call does not fit the rig's present state"),
    ErrorKind.store: (503, "the store refused the write (read-only, locked, ...); 507 when the disk is full"),
    ErrorKind.unreachable: (503, "the PLC or the rig process cannot be reached: try again later"),
    ErrorKind.internal: (500, "the rig process failed unexpectedly; its log has the details"),
}

# The one refinement: a store refusal whose SQLite error is one of these has this status instead.
STORE_SQLITE_STATUS: Mapping[str, int] = {"SQLITE_FULL": 507}

HTTP_STATUS: Mapping[ErrorKind, int] = {kind: status for kind, (status, _) in ERRORS.items()}


def http_status(kind: ErrorKind | str, sqlite_error: str | None = None) -> int:
    """The HTTP status of a refusal of ``kind`` (``sqlite_error``: the store's SQLite error name)."""
    kind = ErrorKind(kind)
    if kind == ErrorKind.store and sqlite_error is not None and sqlite_error in STORE_SQLITE_STATUS:
        return STORE_SQLITE_STATUS[sqlite_error]
    return HTTP_STATUS[kind]


class DiagnosisInputError(RigError, ValueError):
    """The sweep cannot be diagnosed (missing runs, unusable records, too few frequencies, ...)."""


def catalogue() -> dict[str, object]:
    """The table as JSON (``GET /api/protocol``'s ``errors``)."""
    return {
        "kinds": {kind.value: {"status": status, "meaning": meaning} for kind, (status, meaning) in ERRORS.items()},
        "store_sqlite_status": dict(STORE_SQLITE_STATUS),
    }
