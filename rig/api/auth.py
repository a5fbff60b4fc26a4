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
    def __init__(self, token: str, lifetime_s: float | None = None, clock=time.monotonic):
        problem = token_problem(token)
        if problem is not None:
            raise ConfigError(f"the API token is not usable: {problem} (set RIG_API_TOKEN or [service] api_token)")
        if lifetime_s is not None and not lifetime_s > 0:
            lifetime_s = None  # 0 = never expires
        self.lifetime_s = lifetime_s
        self._clock = clock
        self._token = token
        self._issued = clock()
        self._lock = threading.Lock()
        self._on_rotate: list = []  # called with no argument after each rotation (the e-stop listener's hash)

    def expires_in_s(self) -> float | None:
        if self.lifetime_s is None:
            return None
        with self._lock:
            return max(self._issued + self.lifetime_s - self._clock(), 0.0)

    def estop_auth(self) -> dict:
        """What the rig process's e-stop listener checks (wire.EstopAuth): the token's SHA-256 and
        the seconds it has left; the token itself never leaves this process."""
        with self._lock:
            sha = hashlib.sha256(self._token.encode("ascii")).hexdigest()
        return {"sha256": sha, "expires_in_s": self.expires_in_s()}

    def on_rotate(self, callback) -> None:
        self._on_rotate.append(callback)

    def rotate(self, new: str | None = None) -> str:
        new = new or secrets.token_urlsafe(24)
        problem = token_problem(new)
        if problem is not None:
            raise TokenRejected(f"the new token was refused and the old one stays valid: {problem}")
        with self._lock:
            self._token = new
            self._issued = self._clock()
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
        with self._lock:
            ok = hmac.compare_digest(sent, self._token.encode("ascii"))
            expired = self.lifetime_s is not None and self._clock() - self._issued >= self.lifetime_s
        if not ok:
            raise HTTPException(401, "the bearer token is wrong (or was rotated)", headers={"WWW-Authenticate": "Bearer"})
        if expired:
            raise HTTPException(
                401,
                f"the bearer token has expired (lifetime {self.lifetime_s:g} s); restart the service with a new token",
                headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
            )
