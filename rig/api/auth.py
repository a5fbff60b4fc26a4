"""Bearer-token guard for every mutating call (e-stop excepted: it always works).

The token can be rotated at run time; the old one is refused from then on.
Tokens are compared in constant time.
"""

from __future__ import annotations

import hmac
import secrets
import threading

from fastapi import HTTPException, Request


class TokenGuard:
    def __init__(self, token: str):
        if not token or len(token) < 8:
            raise ValueError("the API token must be at least 8 characters (set RIG_API_TOKEN or [service] api_token)")
        self._token = token
        self._lock = threading.Lock()

    def rotate(self, new: str | None = None) -> str:
        new = new or secrets.token_urlsafe(24)
        if len(new) < 8:
            raise ValueError("the new token must be at least 8 characters")
        with self._lock:
            self._token = new
        return new

    def check(self, request: Request) -> None:
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        if scheme.lower() != "bearer" or not given:
            raise HTTPException(401, "this call needs 'Authorization: Bearer <token>'", headers={"WWW-Authenticate": "Bearer"})
        with self._lock:
            ok = hmac.compare_digest(given.strip().encode(), self._token.encode())
        if not ok:
            raise HTTPException(401, "the bearer token is wrong (or was rotated)", headers={"WWW-Authenticate": "Bearer"})
