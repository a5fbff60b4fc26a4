"""The kinds of refusal and their HTTP status are one table (rig/protocol/errors.py, issue 28):
every kind has one status, and the three users agree with it: the rig process's classification
(``wire.error_kind``), the API's status (``rig.api.app._status_of``) and the API side's exception
for a refusal that crossed the channel (``rig.protocol.channel.remote_error``).

Unit tier: no sockets; the exceptions are made in-process."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rig.api.app import _status_of
from rig.errors import ConfigError, RigError
from rig.plc.errors import PlcConnectionError, PlcFault, PlcTimeout, PlcValueError
from rig.protocol import errors
from rig.protocol.errors import ERRORS, HTTP_STATUS, STORE_SQLITE_STATUS, DiagnosisInputError, ErrorKind, http_status
from rig.store.errors import NotFoundError, StoreError
from rig.protocol import wire
from rig.protocol.channel import RemoteInternalError, remote_error
from rig.sweep.paths import BadPath, NotFound, PathOutsideRoot

RIG = Path(__file__).resolve().parents[2] / "rig"

# one or more exceptions of each kind, with the status the API answered before the table (issue 25's list)
SAMPLES = [
    (NotFound("there is no sweep 9"), ErrorKind.not_found, 404),
    (NotFoundError("/x.db", "read sweep 9", "there is no sweep 9"), ErrorKind.not_found, 404),
    (PathOutsideRoot("'..' leads out of the root"), ErrorKind.outside_root, 403),
    (ConfigError("periods must be > 0"), ErrorKind.invalid, 422),
    (PlcValueError("command 140 % is out of range"), ErrorKind.invalid, 422),
    (BadPath("a NUL byte in the name"), ErrorKind.invalid, 422),
    (DiagnosisInputError("the sweep holds no runs"), ErrorKind.invalid, 422),
    (RigError("sweep 3 is running"), ErrorKind.conflict, 409),
    (PlcFault("the PLC reports fault 7"), ErrorKind.conflict, 409),
    (StoreError("/x.db", "add run", "the disk is full", "SQLITE_FULL"), ErrorKind.store, 507),
    (StoreError("/x.db", "add run", "the database is read-only", "SQLITE_READONLY"), ErrorKind.store, 503),
    (StoreError("/x.db", "add run", "locked"), ErrorKind.store, 503),
    (PlcConnectionError("no answer from 192.168.0.1"), ErrorKind.unreachable, 503),
    (PlcTimeout("no answer within 2 s"), ErrorKind.unreachable, 503),
    (KeyError("a bug"), ErrorKind.internal, 500),
]


def test_every_kind_has_one_row_with_one_status():
    assert list(ERRORS) == list(ErrorKind)
    assert set(HTTP_STATUS) == set(ErrorKind)
    for kind, (status, meaning) in ERRORS.items():
        assert isinstance(status, int) and 400 <= status < 600, kind
        assert meaning.strip(), kind
        assert http_status(kind) == status == http_status(kind.value)
    # the only refinement: a full disk is 507, for store refusals only
    assert http_status(ErrorKind.store, "SQLITE_FULL") == STORE_SQLITE_STATUS["SQLITE_FULL"] == 507
    assert http_status(ErrorKind.internal, "SQLITE_FULL") == 500
    assert http_status(ErrorKind.store, "SQLITE_READONLY") == 503


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError):
        http_status("teapot")


def test_the_samples_cover_every_kind():
    assert {kind for _, kind, _ in SAMPLES} == set(ErrorKind)


def test_the_wire_carries_the_protocols_kinds():
    assert wire.WireError.model_fields["kind"].annotation is ErrorKind
    assert not hasattr(wire, "ERRORS") and "class ErrorKind" not in (RIG / "protocol" / "wire.py").read_text()


@pytest.mark.parametrize("err, kind, status", SAMPLES, ids=lambda v: type(v).__name__ if isinstance(v, BaseException) else str(v))
def test_the_three_users_agree(err, kind, status):
    # the rig process classifies it ...
    assert wire.error_kind(err) == kind
    sent = wire.wire_error(err)
    assert sent.kind == kind and http_status(sent.kind, sent.sqlite_error) == status
    # ... the API side makes an exception of the same kind from the line ...
    got = remote_error(wire.WireError.model_validate_json(sent.model_dump_json()))
    assert wire.error_kind(got) == kind
    if kind == ErrorKind.internal:
        assert isinstance(got, RemoteInternalError) and not isinstance(got, RigError)  # the API's 500 handler
        assert "the rig process failed: KeyError" in str(got)
        return
    assert str(got) == str(err)
    # ... and answers both, the rig's own and the one that crossed, with the table's status
    assert _status_of(err) == _status_of(got) == status


def test_diagnosis_input_error_is_defined_once_and_is_the_same_class_everywhere():
    defined = [p.relative_to(RIG).as_posix() for p in RIG.rglob("*.py")
               if re.search(r"^class DiagnosisInputError\b", p.read_text(), re.M)]
    assert defined == ["protocol/errors.py"]
    import rig.diagnose
    import rig.diagnose.residuals
    import rig.sweep.core

    assert rig.diagnose.DiagnosisInputError is rig.diagnose.residuals.DiagnosisInputError is errors.DiagnosisInputError
    assert rig.sweep.core.DiagnosisInputError is errors.DiagnosisInputError


def test_no_other_module_maps_errors_to_statuses():
    """The status of a refusal is the table's: no module writes its own chain of isinstance to 4xx/5xx."""
    app = (RIG / "api" / "app.py").read_text()
    assert "507" not in app and "isinstance(err, StoreError)" not in app
    for part in ("protocol", "api", "sweep"):  # the channel's shared part, its client and its servers
        channel = (RIG / part / "channel.py").read_text()
        assert "wire.ErrorKind" not in channel
    estop = (RIG / "sweep" / "estop_http.py").read_text()
    assert "http_status(e.kind)" in estop


def test_the_catalogue_is_the_table():
    cat = errors.catalogue()
    assert cat["kinds"] == {k.value: {"status": s, "meaning": m} for k, (s, m) in ERRORS.items()}
    assert cat["store_sqlite_status"] == {"SQLITE_FULL": 507}


def test_the_protocol_imports_neither_process_package_not_even_inside_a_function():
    """Both processes speak rig.protocol; it may not lean on either of them (wire.error_kind used
    to import rig.sweep.paths inside the function for NotFound and PathOutsideRoot)."""
    import ast

    found = []
    for path in sorted((RIG / "protocol").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found += [f"{path.name}:{node.lineno} {n}" for n in names if n.split(".")[:2] in (["rig", "sweep"], ["rig", "api"])]
    assert found == []
    import rig.sweep.paths

    assert rig.sweep.paths.NotFound is errors.NotFound and rig.sweep.paths.PathOutsideRoot is errors.PathOutsideRoot
