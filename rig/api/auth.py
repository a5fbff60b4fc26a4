"""Bearer-token guard for every mutating call (e-stop excepted: it always works).

The token can be rotated at run time; the old one is refused from then on.
With a lifetime (``[service] token_lifetime_s`` > 0) a token is also refused
once it is older than that, counted from when it was issued (start-up or the
rotation that made it); rotate before then, or restart the service with a new
``RIG_API_TOKEN``. Tokens are compared in constant time and never logged or
put into an error message.

A token, the first as much as a rotated one, must be 8 to 200 printable ASCII characters
without spaces (``!`` to ``~``). The check compares the bytes sent with the bytes stored, as
they are: nothing is stripped on either side. (Rotating to ``" padded-token-1 "`` used to be
accepted, and then no token matched until a restart: the check stripped what was sent but
not what was stored. A token with characters above U+00FF did the same: a header cannot
carry them.)

Only the token's SHA-256 is kept, never the token; ``rig serve`` keeps it in a record that all its
API workers and the e-stop listener share (rig.sweep.token_record).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
import threading
import time

from fastapi import HTTPException, Request

from rig.errors import ConfigError, RigError
from rig.sweep.token_record import TokenRecord, TokenRecordUnreadable, TokenState

log = logging.getLogger(__name__)

TOKEN_MIN, TOKEN_MAX = 8, 200


class TokenRejected(RigError, ValueError):
    """A new token that could never be sent back in an Authorization header as it is."""


def token_problem(token) -> str | None:
    """Why ``token`` cannot be a bearer token, or None when it can (the token itself is never quoted)."""
    if not isinstance(token, str) or not token:
        return "it is empty"
    if not TOKEN_MIN <= len(token) <= TOKEN_MAX:
        return f"it has {len(token)} characters; {TOKEN_MIN} to {TOKEN_MAX} are allowed"
    bad = next((i for i, ch in enumerate(token) if not "!" <= ch <= "~"), None)
    if bad is not None:
        ch = token[bad]
        what = "whitespace" if ch.isspace() else f"character U+{ord(ch):04X}"
        return f"character {bad + 1} is {what}; only printable ASCII without spaces ('!' to '~') is allowed"
    return None


class TokenGuard:
    """The token's SHA-256 and its expiry, in this process's memory, or, with ``shared`` (a
    ``TokenRecord``, as ``rig serve`` runs it), in the service's token record, which every API
    worker and the rig process's e-stop listener check: a rotation through one of them holds for
    all. With ``shared`` the clock is the wall clock (``time.time``), as the record's expiry is."""

    def __init__(self, token: str, lifetime_s: float | None = None, clock=None, shared: TokenRecord | None = None):
        problem = token_problem(token)
        if problem is not None:
            raise ConfigError(f"the API token is not usable: {problem} (set RIG_API_TOKEN or [service] api_token)")
        if lifetime_s is not None and not lifetime_s > 0:
            lifetime_s = None  # 0 = never expires
        self._setup(lifetime_s, clock or (time.time if shared is not None else time.monotonic), shared)
        self._sha = _digest(token)
        self._expires_at = self._expiry()
        if shared is not None:
            shared.create(self._state())

    @classmethod
    def attach(cls, shared: TokenRecord, clock=time.time) -> "TokenGuard":
        """A guard of one more API worker: the token is the record's (it never sees the token itself)."""
        try:
            state = shared.current()
        except TokenRecordUnreadable:  # start as the other workers run: refusing token calls (503, naming the file)
            state = TokenState(b"", None, None)  # b"" matches no digest
        if state is None:
            raise ConfigError(f"there is no token record at {shared.path}; API workers are started by `rig serve`")
        guard = cls.__new__(cls)
        guard._setup(state.lifetime_s, clock, shared)
        guard._sha, guard._expires_at = state.sha256, state.expires_at
        return guard

    def _setup(self, lifetime_s, clock, shared) -> None:
        self.lifetime_s = lifetime_s
        self.shared = shared
        self._clock = clock
        self._lock = threading.Lock()
        self._on_rotate: list = []  # called with no argument after each rotation (the e-stop listener's hash)

    def _expiry(self) -> float | None:
        return None if self.lifetime_s is None else self._clock() + self.lifetime_s

    def _state(self) -> TokenState:
        return TokenState(self._sha, self._expires_at, self.lifetime_s)

    def _refresh(self) -> None:
        """Take the shared record's token (one stat while it is unchanged)."""
        if self.shared is None:
            return
        try:
            state = self.shared.current()
        except TokenRecordUnreadable as err:
            raise HTTPException(503, str(err)) from None
        if state is None:  # the service is stopping (the channel directory is gone)
            raise HTTPException(503, f"the token record {self.shared.path} is gone; the service is stopping")
        with self._lock:
            self._sha, self._expires_at, self.lifetime_s = state.sha256, state.expires_at, state.lifetime_s

    def expires_in_s(self) -> float | None:
        with self._lock:
            if self._expires_at is None:
                return None
            return max(self._expires_at - self._clock(), 0.0)

    def estop_auth(self) -> dict:
        """What the rig process's e-stop listener checks (wire.EstopAuth): the token's SHA-256 and
        the seconds it has left; the token itself never leaves this process."""
        with self._lock:
            sha = self._sha.hex()
        return {"sha256": sha, "expires_in_s": self.expires_in_s()}

    def on_rotate(self, callback) -> None:
        self._on_rotate.append(callback)

    def rotate(self, new: str | None = None) -> str:
        """A new token; the old one is refused from now on. With a shared record, a swap of the
        token this guard last checked (``TokenRaced`` if another rotation came first)."""
        new = new or secrets.token_urlsafe(24)
        problem = token_problem(new)
        if problem is not None:
            raise TokenRejected(f"the new token was refused and the old one stays valid: {problem}")
        with self._lock:
            sha, expires_at = _digest(new), self._expiry()
            if self.shared is not None:
                self.shared.swap(self._sha, TokenState(sha, expires_at, self.lifetime_s))
            self._sha, self._expires_at = sha, expires_at
        log.warning("API token rotated; the previous token is refused from now on")
        for callback in self._on_rotate:
            callback()
        return new

    def check(self, request: Request) -> None:
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        given = given.lstrip(" ")  # "Bearer  x": any number of spaces may separate scheme and token
        if scheme.lower() != "bearer" or not given:
            raise HTTPException(401, "this call needs 'Authorization: Bearer <token>'", headers={"WWW-Authenticate": "Bearer"})
        try:
            # Starlette decodes header bytes as Latin-1, so this gives back the bytes sent; the
            # stored token is ASCII (token_problem), so both sides are bytes of the same kind.
            sent = given.encode("latin-1")
        except UnicodeEncodeError:  # not from a real header; it cannot match an ASCII token
            sent = b""
        self._refresh()
        # the digests of the bytes sent and of the token, compared in constant time
        with self._lock:
            ok = hmac.compare_digest(hashlib.sha256(sent).digest(), self._sha)
            expired = self._expires_at is not None and self._clock() >= self._expires_at
        if not ok:
            raise HTTPException(401, "the bearer token is wrong (or was rotated)", headers={"WWW-Authenticate": "Bearer"})
        if expired:
            raise HTTPException(
                401,
                f"the bearer token has expired (lifetime {self.lifetime_s:g} s); restart the service with a new token",
                headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
            )


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("ascii")).digest()
