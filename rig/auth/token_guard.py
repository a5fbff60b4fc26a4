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

Only the token's salted SHA-256 is kept, never the token; ``rig serve`` keeps it in a record that all its
API workers and the e-stop listener share (rig.auth.token_record).
"""

from __future__ import annotations

import logging
import secrets
import threading
import time

from fastapi import HTTPException, Request

from rig.errors import ConfigError, RigError
from rig.auth.token_record import RACED, TokenRaced, TokenRecord, TokenRecordUnreadable, TokenState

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
    """The token's salted SHA-256 and its expiry (a ``TokenState``), in this process's memory, or,
    with ``shared`` (a ``TokenRecord``, as ``rig serve`` runs it), in the service's token record,
    which every API worker and the rig process's e-stop listener check: a rotation through one of
    them holds for all. With ``shared`` the clock is the wall clock (``time.time``), as the
    record's expiry is. A rotation is a compare-and-swap against the token the rotating request
    presented (never against a hash cached here), so of concurrent rotations exactly one wins."""

    def __init__(self, token: str, lifetime_s: float | None = None, clock=None, shared: TokenRecord | None = None):
        problem = token_problem(token)
        if problem is not None:
            raise ConfigError(f"the API token is not usable: {problem} (set RIG_API_TOKEN or [service] api_token)")
        if lifetime_s is not None and not lifetime_s > 0:
            lifetime_s = None  # 0 = never expires
        self._setup(lifetime_s, clock or (time.time if shared is not None else time.monotonic), shared)
        self._tok = TokenState.issue(token.encode("ascii"), self._expiry(), self.lifetime_s)
        if shared is not None:
            shared.create(self._tok)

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
        guard._tok = state
        return guard

    def _setup(self, lifetime_s, clock, shared) -> None:
        self.lifetime_s = lifetime_s
        self.shared = shared
        self._clock = clock
        self._lock = threading.Lock()
        self._rotate_lock = threading.Lock()  # the in-memory compare-and-swap (no shared record)
        self._on_rotate: list = []  # called with no argument after each rotation (the e-stop listener's hash)

    def _expiry(self) -> float | None:
        return None if self.lifetime_s is None else self._clock() + self.lifetime_s

    def _refresh(self) -> TokenState:
        """The token in force: the shared record's (one stat while it is unchanged), else this guard's."""
        if self.shared is None:
            with self._lock:
                return self._tok
        try:
            state = self.shared.current()
        except TokenRecordUnreadable as err:
            raise HTTPException(503, str(err)) from None
        if state is None:  # the service is stopping (the channel directory is gone)
            raise HTTPException(503, f"the token record {self.shared.path} is gone; the service is stopping")
        with self._lock:
            self._tok, self.lifetime_s = state, state.lifetime_s
        return state

    def expires_in_s(self) -> float | None:
        with self._lock:
            if self._tok.expires_at is None:
                return None
            return max(self._tok.expires_at - self._clock(), 0.0)

    def estop_auth(self) -> dict:
        """What the rig process's e-stop listener checks (wire.EstopAuth): the token's salted
        SHA-256, its salt and the seconds it has left; the token itself never leaves this process."""
        with self._lock:
            sha, salt = self._tok.sha256.hex(), self._tok.salt.hex()
        return {"sha256": sha, "salt": salt, "expires_in_s": self.expires_in_s()}

    def on_rotate(self, callback) -> None:
        self._on_rotate.append(callback)

    def rotate(self, new: str | None = None, presented: str | bytes | None = None) -> str:
        """A new token; the old one is refused from now on. ``presented``: the token the rotating
        request sent (its Authorization header, or the header's bytes); the swap happens only if
        that is still the token in force, else ``TokenRaced`` (another rotation came first)."""
        new = new or secrets.token_urlsafe(24)
        problem = token_problem(new)
        if problem is not None:
            raise TokenRejected(f"the new token was refused and the old one stays valid: {problem}")
        sent = _presented_bytes(presented) if presented is not None else None
        new_b = new.encode("ascii")
        if self.shared is not None:
            if sent is None:
                raise TokenRaced("a rotation must present the token it replaces")
            state = self.shared.swap(sent, new_b, self._expiry(), self.lifetime_s)
            with self._lock:
                self._tok = state
        else:
            with self._rotate_lock:
                with self._lock:
                    current = self._tok
                if sent is not None and not current.matches(sent):
                    raise TokenRaced(RACED)
                state = TokenState.issue(new_b, self._expiry(), self.lifetime_s, presented=sent, now=self._clock())
                with self._lock:
                    self._tok = state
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
        sent = _presented_bytes(given)
        state = self._refresh()
        # the salted digests of the bytes sent and of the token, compared in constant time
        ok = state.matches(sent)
        expired = state.expires_at is not None and self._clock() >= state.expires_at
        if not ok:
            if state.just_replaced(sent, self._clock()) and getattr(getattr(request, "url", None), "path", None) == ROTATE_PATH:
                raise HTTPException(409, RACED)  # a rotation from the same token won a moment ago
            raise HTTPException(401, "the bearer token is wrong (or was rotated)", headers={"WWW-Authenticate": "Bearer"})
        if expired:
            raise HTTPException(
                401,
                f"the bearer token has expired (lifetime {self.lifetime_s:g} s); restart the service with a new token",
                headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
            )

    @staticmethod
    def presented(request: Request) -> str:
        """The token a request sent (after ``check`` passed it)."""
        return request.headers.get("authorization", "").partition(" ")[2].lstrip(" ")


ROTATE_PATH = "/api/token/rotate"


def _presented_bytes(given: str | bytes) -> bytes:
    if isinstance(given, bytes):
        return given
    try:
        # Starlette decodes header bytes as Latin-1, so this gives back the bytes sent; the
        # stored token is ASCII (token_problem), so both sides are bytes of the same kind.
        return given.encode("latin-1")
    except UnicodeEncodeError:  # not from a real header; it cannot match an ASCII token
        return b"\x00"
