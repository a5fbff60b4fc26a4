"""Bearer-token guard for every mutating call (e-stop excepted: it always works).

The token can be rotated at run time; the old one is refused from then on.
With a lifetime (``[service] token_lifetime_s`` > 0) a token is also refused
once it is older than that, counted from when it was issued (start-up or the
rotation that made it); rotate before then, or restart the service with a new
``RIG_API_TOKEN``. Tokens are compared in constant time and never logged or
put into an error message.
"""

from __future__ import annotations

import hmac
import logging
import secrets
import threading
import time

from fastapi import HTTPException, Request

from rig.errors import ConfigError

log = logging.getLogger(__name__)


class TokenGuard:
    def __init__(self, token: str, lifetime_s: float | None = None, clock=time.monotonic):
        if not token or len(token) < 8:
            raise ConfigError("the API token must be at least 8 characters (set RIG_API_TOKEN or [service] api_token)")
        if lifetime_s is not None and not lifetime_s > 0:
            lifetime_s = None  # 0 = never expires
        self.lifetime_s = lifetime_s
        self._clock = clock
        self._token = token
        self._issued = clock()
        self._lock = threading.Lock()

    def expires_in_s(self) -> float | None:
        if self.lifetime_s is None:
            return None
        with self._lock:
            return max(self._issued + self.lifetime_s - self._clock(), 0.0)

    def rotate(self, new: str | None = None) -> str:
        new = new or secrets.token_urlsafe(24)
        if len(new) < 8:
            raise ValueError("the new token must be at least 8 characters")
        with self._lock:
            self._token = new
            self._issued = self._clock()
        log.warning("API token rotated; the previous token is refused from now on")
        return new

    def check(self, request: Request) -> None:
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        if scheme.lower() != "bearer" or not given:
            raise HTTPException(401, "this call needs 'Authorization: Bearer <token>'", headers={"WWW-Authenticate": "Bearer"})
        with self._lock:
            ok = hmac.compare_digest(given.strip().encode(), self._token.encode())
            expired = self.lifetime_s is not None and self._clock() - self._issued >= self.lifetime_s
        if not ok:
            raise HTTPException(401, "the bearer token is wrong (or was rotated)", headers={"WWW-Authenticate": "Bearer"})
        if expired:
            raise HTTPException(
                401,
                f"the bearer token has expired (lifetime {self.lifetime_s:g} s); restart the service with a new token",
                headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
            )
