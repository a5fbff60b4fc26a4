"""The API token as every process of one service sees it (several API workers).

``rig serve`` keeps one record in its private channel directory (0700, rig.api.channel.socket_dir): the
token's SHA-256 and its absolute expiry (``time.time()``; None = never), never the token. Every
API worker's guard (rig.auth.token_guard.TokenGuard) and the rig process's e-stop listener
(rig.sweep.estop_http) check the same record, so a rotation through one worker is honoured, and
the old token refused, by all of them from the moment the rotation answers.

- **Written atomically**: a new file (0600) is written, fsynced and put in place with
  ``os.replace``; a reader sees the old record or the new one, never a part.
- **Salted**: the record holds ``SHA-256(salt || token)`` with a fresh random salt per token, so a
  copy of the file left behind (a SIGKILLed service's channel directory) matches no precomputed
  table of token hashes.
- **A rotation is compare-and-swap** against the token the rotating *request presented*, under an
  ``fcntl`` lock of ``token.lock`` (not against a hash some process cached when it checked the
  request: two threads of one worker then both won): of any number of rotations
  from the same token, in any workers, exactly one wins; the others get ``TokenRaced`` and the
  token the winner issued stays the only valid one. The record keeps the replaced token's
  salted hash and when it was replaced (``previous``), so that a rotation from it that arrives
  just after the winner is told it lost the race (409) rather than that its token is wrong.
- **Re-read when its stat changes**: ``current()`` costs one ``os.stat`` while the record is
  unchanged. Each write gives the file an mtime strictly above the previous one, so a new record
  never looks like one already seen (not even with a reused inode within one clock tick).
"""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import json
import os
import time
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from rig.errors import RigError

TOKEN_FILE = "token.json"
LOCK_FILE = "token.lock"
SALT_BYTES = 16
RACE_WINDOW_S = 30.0  # a rotation from the token replaced this recently lost a race (409), not a 401


class TokenRaced(RigError):
    """A rotation found the record changed by another rotation first; nothing was changed."""


class TokenRecordUnreadable(RigError):
    """The record is there but cannot be read as one (it was tampered with, or the disk failed)."""


def salted_digest(salt: bytes, token: bytes) -> bytes:
    return hashlib.sha256(salt + token).digest()


@dataclass(frozen=True)
class TokenState:
    sha256: bytes  # SHA-256(salt || token), 32 bytes
    expires_at: float | None  # time.time() after which the token is refused; None = never
    lifetime_s: float | None  # the lifetime each token gets when issued (the refusal names it)
    salt: bytes = b""  # b"": the plain SHA-256 of the token (a record of an older version)
    previous: bytes | None = None  # the salted hash of the token this one replaced (same salt)
    replaced_at: float | None = None  # time.time() of that rotation

    @classmethod
    def issue(cls, token: bytes, expires_at: float | None, lifetime_s: float | None,
              presented: bytes | None = None, now: float | None = None) -> "TokenState":
        """A new token's state with a fresh salt; ``presented``: the token it replaces (a rotation, at ``now``)."""
        salt = os.urandom(SALT_BYTES)
        if presented is None:
            return cls(salted_digest(salt, token), expires_at, lifetime_s, salt)
        return cls(salted_digest(salt, token), expires_at, lifetime_s, salt, salted_digest(salt, presented),
                   time.time() if now is None else now)

    def matches(self, token: bytes) -> bool:
        """Whether ``token`` (the bytes sent) is this state's token; constant time."""
        return hmac.compare_digest(salted_digest(self.salt, token), self.sha256)

    def just_replaced(self, token: bytes, now: float | None = None) -> bool:
        """Whether ``token`` is the one this state replaced, within ``RACE_WINDOW_S`` of that."""
        if self.previous is None or self.replaced_at is None:
            return False
        recent = 0 <= (time.time() if now is None else now) - self.replaced_at < RACE_WINDOW_S
        return hmac.compare_digest(salted_digest(self.salt, token), self.previous) and recent


class TokenRecord:
    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.lock_path = self.path.with_name(LOCK_FILE)
        self._mu = threading.Lock()
        self._seen: tuple | None = None  # the stat the cached state was read at
        self._state: TokenState | None = None

    @classmethod
    def in_dir(cls, channel_dir: str | os.PathLike) -> "TokenRecord":
        return cls(Path(channel_dir) / TOKEN_FILE)

    # ------------------------------------------------------------ reading

    def current(self) -> TokenState | None:
        """The record as it is now (None when there is none); one stat while it is unchanged."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        key = (st.st_ino, st.st_mtime_ns, st.st_size)
        with self._mu:
            if key == self._seen and self._state is not None:
                return self._state
        state = self._read()
        with self._mu:
            self._seen, self._state = key, state
        return state

    def _read(self) -> TokenState:
        try:
            data = json.loads(self.path.read_bytes())
            sha = bytes.fromhex(data["sha256"])
            if len(sha) != 32:
                raise ValueError("not a SHA-256")
            expires_at = None if data["expires_at"] is None else float(data["expires_at"])
            lifetime = None if data.get("lifetime_s") is None else float(data["lifetime_s"])
            salt = bytes.fromhex(data.get("salt") or "")
            previous = None if data.get("previous") is None else bytes.fromhex(data["previous"])
            replaced_at = None if data.get("replaced_at") is None else float(data["replaced_at"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise TokenRecordUnreadable(f"the token record {self.path} cannot be read ({err}); "
                                        "calls that need the token are refused until `rig serve` restarts") from None
        return TokenState(sha, expires_at, lifetime, salt, previous, replaced_at)

    # ------------------------------------------------------------ writing

    @contextmanager
    def _locked(self):
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # releases the lock

    def _write(self, state: TokenState) -> None:
        body = json.dumps({"sha256": state.sha256.hex(), "salt": state.salt.hex(), "expires_at": state.expires_at,
                           "lifetime_s": state.lifetime_s,
                           "previous": None if state.previous is None else state.previous.hex(),
                           "replaced_at": state.replaced_at}).encode()
        try:
            previous = os.stat(self.path).st_mtime_ns
        except FileNotFoundError:
            previous = 0
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, body)
            os.fsync(fd)
        finally:
            os.close(fd)
        st = os.stat(tmp)
        mtime = max(st.st_mtime_ns, previous + 1)  # strictly newer than any record seen before
        os.utime(tmp, ns=(mtime, mtime))
        os.replace(tmp, self.path)

    def create(self, state: TokenState) -> None:
        """The first record of a service (``rig serve`` at start-up)."""
        with self._locked():
            self._write(state)

    def swap(self, presented: bytes, new_token: bytes, expires_at: float | None, lifetime_s: float | None) -> TokenState:
        """Replace the record by ``new_token``'s only if it still holds ``presented``, the token the
        rotating request sent (else ``TokenRaced``); the new state, with a fresh salt."""
        with self._locked():
            now = self._read() if self.path.exists() else None
            if now is None or not now.matches(presented):
                raise TokenRaced(RACED)
            new = TokenState.issue(new_token, expires_at, lifetime_s, presented=presented)
            self._write(new)
            return new


RACED = ("the token was rotated by another call at the same moment; this rotation was not made, "
         "and the token that call issued is the valid one")
