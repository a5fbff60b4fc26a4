"""The wire protocol between the API process(es) and the rig process: typed records, one JSON
line each way per call.

The rig process owns the PLC client, its heartbeat, the e-stop, the runner and the only
writable store; an API process reads the store and sends these commands. A call is one
``Call`` line (its ``command`` is one of the records below, told apart by ``op``), answered by
one ``Reply`` line. A refusal travels as a ``WireError``: its ``kind`` says what the HTTP status
is (the table in rig.protocol.errors), its ``type`` and ``message`` what the rig said, so the
engineer reads the rig's own words.

The e-stop has a socket and a thread of its own in the rig process (``EstopCall``); no queue of
commands or reads stands before it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

from rig.errors import RigError
from rig.protocol.errors import ErrorKind, NotFound, PathOutsideRoot
from rig.protocol.request import SweepRequest

PROTOCOL = 1
ABORT_WAIT_S = 10.0  # how long an abort call waits (in the rig process) for the sweep to have ended
MAX_LINE_BYTES = 64 * 1024 * 1024  # a diagnosis result is the largest answer (a few hundred KB)


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------ commands


class StartSweep(_Record):
    op: Literal["start"] = "start"
    request: SweepRequest
    confirms: int | None = None  # the model version this sweep confirms
    # the caller's wait ends then (epoch seconds): a rig process still planning at that moment
    # creates nothing, so a start whose caller was told "not known" never moves the outputs later
    deadline_unix: float | None = None


class SweepCommand(_Record):
    op: Literal["pause", "resume", "abort"]
    sweep_id: int


class ResetPlc(_Record):
    op: Literal["reset"] = "reset"


class DiagnoseSweep(_Record):
    op: Literal["diagnose"] = "diagnose"
    sweep_id: int


class ImportFolder(_Record):
    op: Literal["import"] = "import"
    folder: str


class StatusQuery(_Record):
    op: Literal["status"] = "status"


class CreateModel(_Record):
    """A new model version: from a diagnosis, or from values given (checked by the rig process)."""

    op: Literal["model_create"] = "model_create"
    from_diagnosis: int | None = None
    parameters: dict[str, float] | None = None
    label: str = ""
    created_by: str


class ActivateModel(_Record):
    op: Literal["model_activate"] = "model_activate"
    model_id: int
    by: str


class AdoptModelFile(_Record):
    """``rig serve --model FILE``: the version with exactly these values (made if new), activated."""

    op: Literal["model_adopt_file"] = "model_adopt_file"
    overlay: dict[str, float]
    label: str
    by: str


class EstopAuth(_Record):
    """The API token as the e-stop listener checks it (rig.sweep.estop_http): its SHA-256, never
    the token, and the seconds it has left (None: no lifetime). Sent at start and after a rotation."""

    op: Literal["estop_auth"] = "estop_auth"
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")  # SHA-256(salt || token)
    salt: str = Field("", pattern=r"^([0-9a-f]{2}){0,64}$")
    expires_in_s: float | None = Field(None, ge=0)


Command = Annotated[Union[StartSweep, SweepCommand, ResetPlc, DiagnoseSweep, ImportFolder, StatusQuery,
                          CreateModel, ActivateModel, AdoptModelFile, EstopAuth],
                    Field(discriminator="op")]


class Call(_Record):
    protocol: int = PROTOCOL
    command: Command


class EstopCall(_Record):
    """The one message of the e-stop channel."""

    op: Literal["estop"] = "estop"
    protocol: int = PROTOCOL


# ------------------------------------------------------------------ answers


class WireError(_Record):
    kind: ErrorKind
    type: str
    message: str
    sqlite_error: str | None = None


class Reply(_Record):
    ok: bool
    result: Any = None
    error: WireError | None = None


class StartResult(_Record):
    id: int


class AbortResult(_Record):
    id: int
    requested: str
    ended: bool


class EstopResult(_Record):
    estop: bool
    aborted_sweep: int | None


class RigStatus(_Record):
    """What the rig process tells of itself, for ``GET /api/health``."""

    pid: int
    plc: dict[Any, Any]
    export_folder: dict[Any, Any]
    active_sweep: int | None
    diagnosing: int | None
    interrupted_on_startup: list[int]
    estop_listener: dict[Any, Any] | None = None  # {"port", "path", "error"} of rig.sweep.estop_http
    presence: dict[Any, Any] | None = None  # the operator's presence (rig.sweep.presence.Presence.info)


# ------------------------------------------------------------------ errors both ways


def error_kind(err: BaseException) -> ErrorKind:
    """Which kind of refusal an exception is; ``rig.protocol.errors.http_status`` gives its status."""
    from rig.plc.errors import PlcConnectionError, PlcTimeout
    from rig.store.errors import NotFoundError, StoreError

    if isinstance(err, (NotFound, NotFoundError)):
        return ErrorKind.not_found
    if isinstance(err, PathOutsideRoot):
        return ErrorKind.outside_root
    if isinstance(err, StoreError):
        return ErrorKind.store
    if isinstance(err, (PlcConnectionError, PlcTimeout)):
        return ErrorKind.unreachable
    if isinstance(err, ValueError) and isinstance(err, RigError):
        return ErrorKind.invalid
    if isinstance(err, RigError):
        return ErrorKind.conflict
    return ErrorKind.internal


def wire_error(err: BaseException) -> WireError:
    kind = error_kind(err)
    message = str(err) if kind != ErrorKind.internal else f"the rig process failed: {type(err).__name__}: {err}"
    return WireError(kind=kind, type=type(err).__name__, message=message, sqlite_error=getattr(err, "sqlite_error", None))
