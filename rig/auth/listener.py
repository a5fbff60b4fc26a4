"""The e-stop listener's check of the API token (rig.sweep.estop_http, in the rig process).

The rig process never holds the token: it checks a bearer token against the token's salted
SHA-256 and expiry, read from the service's token record (``rig serve``) or as the API sent them
(``wire.EstopAuth``).
"""

from __future__ import annotations

import hashlib
import threading
import time

from rig.auth.token_record import TokenRecord, TokenRecordUnreadable, TokenState
from rig.protocol import wire


def token_sha256(token: str) -> str:
    return hashlib.sha256(token.encode("ascii")).hexdigest()


class ListenerAuth:
    """The API token's SHA-256 and when it expires: from the service's token record when there
    is one (``rig serve``: rig.auth.token_record, shared with every API worker; its expiry is
    ``time.time()``), else as the API last sent it (``wire.EstopAuth``; time.monotonic; None = never)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._state: TokenState | None = None
        self.record: TokenRecord | None = None

    def set(self, auth: wire.EstopAuth) -> None:
        expires_at = None if auth.expires_in_s is None else time.monotonic() + auth.expires_in_s
        with self._lock:
            self._state = TokenState(bytes.fromhex(auth.sha256), expires_at, None, bytes.fromhex(auth.salt))

    def _current(self) -> tuple[TokenState | None, float] | str:
        """(the token's state, now on its expiry's clock), or why there is none to check against."""
        if self.record is not None:
            try:
                state = self.record.current()
            except TokenRecordUnreadable as err:
                return f"{err}; use POST /api/estop"
            if state is not None:
                return state, time.time()
        with self._lock:
            return self._state, time.monotonic()

    def check(self, authorization: str | None) -> tuple[int, str] | None:
        """None when the header carries the shared token, else (status, why)."""
        current = self._current()
        if isinstance(current, str):
            return 503, current
        state, now = current
        if state is None:
            return 503, "the API has not shared its token with the rig process yet; use POST /api/estop"
        scheme, _, given = (authorization or "").partition(" ")
        given = given.lstrip(" ")
        if scheme.lower() != "bearer" or not given:
            return 401, "this e-stop needs 'Authorization: Bearer <token>' (POST /api/estop needs none)"
        try:
            sent = given.encode("latin-1")
        except UnicodeEncodeError:
            sent = b"\x00"  # matches no ASCII token
        if not state.matches(sent):
            return 401, "the bearer token is wrong (or was rotated)"
        if state.expires_at is not None and now >= state.expires_at:
            return 401, "the bearer token has expired; restart the service with a new token"
        return None

