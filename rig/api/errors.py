"""The API's error path, made total: whatever a client sends, the answer to a refused call is a
JSON body with a one-line ``detail``, and building that answer cannot fail itself.

The 422 handler used to echo the client's input back. Python's JSON encoder cannot write NaN or
infinity as JSON (``JSONResponse`` refuses them) and UTF-8 cannot hold a lone surrogate, so
``NaN``, ``1e999`` or ``"\\ud83d"`` in a request turned a validation error into a 500.
``json_safe`` makes any value writable: non-finite floats become their names as strings, lone
surrogates become ``\\udXXX`` escapes, and long strings are cut short. Every handler here
answers through ``SafeJSONResponse``, which applies it.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from rig.errors import RigError
from rig.suggest import did_you_mean

log = logging.getLogger(__name__)

ECHO_CHARS = 200  # an echoed input is cut to this many characters
ECHO_ITEMS = 20  # ... and an echoed list or dict to this many entries
ECHO_DEPTH = 6
DETAIL_CHARS = 2000  # the message of an error answer


def safe_text(text: str, limit: int | None = ECHO_CHARS) -> str:
    """``text`` as UTF-8-encodable text (a lone surrogate becomes ``\\udXXX``), cut to ``limit`` characters."""
    if limit is not None and len(text) > limit:
        text = text[:limit] + f"… ({len(text)} characters)"
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def json_safe(value, depth: int = 0):
    """A copy of ``value`` that ``json.dumps(allow_nan=False)`` can always write."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int):
        # past Python's int-to-text limit (4300 digits) str() itself fails
        return value if abs(value) < 10**300 else f"an integer of about {value.bit_length() * 0.30103:.0f} digits"
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)  # 'nan', 'inf', '-inf'
    if isinstance(value, str):
        return safe_text(value)
    if isinstance(value, bytes):
        return safe_text(value.decode("utf-8", "backslashreplace"))
    if depth >= ECHO_DEPTH:
        return "…"
    if isinstance(value, dict):
        items = list(value.items())
        out = {safe_text(str(k), 100): json_safe(v, depth + 1) for k, v in items[:ECHO_ITEMS]}
        if len(items) > ECHO_ITEMS:
            out["…"] = f"{len(items) - ECHO_ITEMS} more"
        return out
    if isinstance(value, (list, tuple, set, frozenset)):
        items = list(value)
        listed = [json_safe(v, depth + 1) for v in items[:ECHO_ITEMS]]
        if len(items) > ECHO_ITEMS:
            listed.append(f"… {len(items) - ECHO_ITEMS} more")
        return listed
    try:
        return safe_text(str(value))
    except Exception:  # noqa: BLE001 - a value whose str() fails (e.g. a huge int inside an exception)
        return f"<{type(value).__name__}>"


class SafeJSONResponse(JSONResponse):
    """A JSONResponse whose rendering cannot fail: the content goes through ``json_safe`` first."""

    def render(self, content) -> bytes:
        safe = json_safe(content)
        if isinstance(content, dict) and isinstance(content.get("detail"), str):
            # the message is the service's own sentence (already cut by its handler): echoed
            # values are cut short, the sentence that says what happened is not
            safe["detail"] = safe_text(content["detail"], DETAIL_CHARS)
        return json.dumps(safe, ensure_ascii=True, allow_nan=False, separators=(",", ":")).encode("ascii")


def _text(obj) -> str:
    try:
        return safe_text(str(obj), None)
    except Exception:  # noqa: BLE001
        return f"<{type(obj).__name__}>"


def validation_message(err: RequestValidationError, fields: Sequence[str] = ()) -> str:
    """One line naming each bad field and what is wrong with it. A field the body's model does not
    have comes first (it is the likely cause of the rest: a mistyped ``frequency_hz`` leaves
    ``frequencies_hz`` missing), named with the closest of ``fields`` (the model's own)."""
    unknown, parts = [], []
    for e in err.errors():
        path = [p for p in e.get("loc", ()) if p != "body"]
        loc = ".".join(_text(p) for p in path)
        if e.get("type") == "extra_forbidden" and loc:
            hint = did_you_mean(str(path[0]), fields) if len(path) == 1 and isinstance(path[0], str) else ""
            unknown.append(f"unknown field {loc}{_text(hint)}")
            continue
        msg = _text(e.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    parts = unknown + parts
    # one line, whatever the client named its keys (a key "a\nb" used to break the line)
    text = "; ".join(parts).replace("\r", "\\r").replace("\n", "\\n")
    return safe_text(text, DETAIL_CHARS) or "invalid request"


def body_fields(request: Request) -> list[str]:
    """The field names of the route's request-body model (none if it has no model body)."""
    field = getattr(request.scope.get("route"), "body_field", None)
    model = getattr(getattr(field, "field_info", None), "annotation", None)
    names = getattr(model, "model_fields", None)
    return list(names) if isinstance(names, dict) else []


def _validation_errors(err: RequestValidationError) -> list:
    out = []
    for e in err.errors()[:ECHO_ITEMS]:
        item = {k: e[k] for k in ("type", "loc", "msg", "input") if k in e}
        if "ctx" in e:
            item["ctx"] = {k: _text(v) for k, v in e["ctx"].items()}
        out.append(item)
    return out


def install_error_handlers(app: FastAPI, status_of) -> None:
    """Register the handlers; ``status_of(err)`` maps a RigError to its HTTP status."""

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, err: RequestValidationError):
        return SafeJSONResponse({"detail": validation_message(err, body_fields(request)), "errors": _validation_errors(err)},
                                status_code=422)

    @app.exception_handler(RigError)
    async def _rig_error(request: Request, err: RigError):
        return SafeJSONResponse({"detail": safe_text(_text(err), DETAIL_CHARS), "error": type(err).__name__},
                                status_code=status_of(err))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, err: StarletteHTTPException):
        detail = err.detail if isinstance(err.detail, str) and err.detail.strip() else _default_detail(err.status_code)
        return SafeJSONResponse({"detail": detail}, status_code=err.status_code, headers=getattr(err, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, err: Exception):
        # a bug: logged with its traceback; the client gets a message, never a traceback
        log.exception("unexpected error in %s %s", request.method, safe_text(request.url.path))
        return SafeJSONResponse({"detail": f"internal error ({type(err).__name__}); the service log has the details",
                                 "error": type(err).__name__}, status_code=500)


def _default_detail(status: int) -> str:
    from http import HTTPStatus

    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return f"HTTP {status}"


MAX_EVENT_ID_DIGITS = 19  # ids are int64 in SQLite and on the bus


def parse_event_id(header: str | None, default: int) -> int:
    """``Last-Event-ID`` as the bus's event id; a header that is no plain ASCII number of at most 19 digits
    is ignored (the stream starts from ``default``), as the SSE spec says of an id a client cannot have got.

    ``str.isdigit`` is true for '²' and other unicode digits, which ``int`` refuses, and a 5000-digit
    id is past Python's int-from-text limit: both used to answer 500."""
    if header is None:
        return default
    value = header.strip()
    if value and len(value) <= MAX_EVENT_ID_DIGITS and value.isascii() and value.isdigit():
        return int(value)
    return default
