"""One API token for every API worker and the rig process's e-stop listener (rig.auth.token_record).

Each guard here stands for one worker process: its own ``TokenRecord`` object (its own stat
cache and its own file descriptors for the lock), the same file. The cross-process run is in
tests/integration/test_serve_workers.py."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import threading

import pytest
from fastapi import HTTPException

from rig.auth.token_guard import TokenGuard
from rig.auth.listener import ListenerAuth
from rig.auth.token_record import TokenRaced, TokenRecord, TokenState

OLD, NEW = "first-token-0123456789", "second-token-9876543210"


class Req:
    def __init__(self, token):
        self.headers = {"authorization": f"Bearer {token}"}


def refused(guard, token) -> str:
    with pytest.raises(HTTPException) as err:
        guard.check(Req(token))
    assert err.value.status_code in (401, 503)
    return err.value.detail


def listener_auth(tmp_path) -> ListenerAuth:
    auth = ListenerAuth()
    auth.record = TokenRecord.in_dir(tmp_path)
    return auth


def test_a_rotation_through_one_worker_holds_for_the_others_and_the_estop_listener(tmp_path):
    first = TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))  # rig serve's main process writes it
    a = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    b = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    estop = listener_auth(tmp_path)
    for g in (first, a, b):
        g.check(Req(OLD))
    assert estop.check(f"Bearer {OLD}") is None

    assert a.rotate(NEW, presented=OLD) == NEW
    for g in (first, a, b):
        assert refused(g, OLD) == "the bearer token is wrong (or was rotated)"
        g.check(Req(NEW))
    assert estop.check(f"Bearer {OLD}") == (401, "the bearer token is wrong (or was rotated)")
    assert estop.check(f"Bearer {NEW}") is None
    # and back through another worker
    b.rotate(OLD + "-3", presented=NEW)
    assert refused(a, NEW).startswith("the bearer token is wrong")
    a.check(Req(OLD + "-3"))


def test_the_record_holds_the_hash_only_in_a_private_file(tmp_path):
    TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path)).rotate(NEW, presented=OLD)
    rec = TokenRecord.in_dir(tmp_path)
    body = rec.path.read_bytes()
    assert OLD.encode() not in body and NEW.encode() not in body
    # salted (issue 25): the plain SHA-256 of a token, which a table of hashes would match, is not in it
    assert hashlib.sha256(NEW.encode()).hexdigest().encode() not in body
    assert hashlib.sha256(OLD.encode()).hexdigest().encode() not in body
    data = json.loads(body)
    assert len(bytes.fromhex(data["salt"])) == 16
    assert data["sha256"] == hashlib.sha256(bytes.fromhex(data["salt"]) + NEW.encode()).hexdigest()
    assert stat.S_IMODE(os.stat(rec.path).st_mode) == 0o600
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []  # nothing half-written left


def test_a_rotation_is_compare_and_swap_on_the_old_hash(tmp_path):
    TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))
    a = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    b = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    a.rotate(NEW, presented=OLD)
    # b's request presented OLD: its rotation must not overwrite a's
    with pytest.raises(TokenRaced, match="rotated by another call"):
        b.rotate("third-token-000000000", presented=OLD)
    b.check(Req(NEW))
    assert refused(b, "third-token-000000000").startswith("the bearer token is wrong")


def test_of_many_simultaneous_rotations_from_one_token_exactly_one_wins(tmp_path):
    TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))
    guards = [TokenGuard.attach(TokenRecord.in_dir(tmp_path)) for _ in range(8)]
    start = threading.Barrier(len(guards))
    won, lost = [], []

    def rotate(i, g):
        start.wait()
        try:
            won.append(g.rotate(f"token-of-worker-{i:02d}", presented=OLD))
        except TokenRaced:
            lost.append(i)

    threads = [threading.Thread(target=rotate, args=(i, g)) for i, g in enumerate(guards)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert len(won) == 1 and len(lost) == len(guards) - 1
    check = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    check.check(Req(won[0]))
    assert refused(check, OLD).startswith("the bearer token is wrong")


def test_the_swap_compares_with_the_token_presented_not_the_guards_cached_one(tmp_path):
    """Issue 25.8: two requests through one worker, both presenting OLD. The guard's cached hash
    is NEW after the first rotation, and the second used to swap from it and win as well."""
    g = TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))
    assert g.rotate(NEW, presented=OLD) == NEW
    with pytest.raises(TokenRaced, match="rotated by another call"):
        g.rotate("third-token-000000000", presented=OLD)
    g.check(Req(NEW))
    # and the same for a guard without a shared record (rig demo, the tests' stack)
    m = TokenGuard(OLD)
    m.rotate(NEW, presented=OLD)
    with pytest.raises(TokenRaced):
        m.rotate("third-token-000000000", presented=OLD)
    m.check(Req(NEW))


def test_every_write_is_seen_even_within_one_clock_tick(tmp_path):
    """The guards re-read only when the file's stat changes; each record gets a newer mtime."""
    g = TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))
    reader = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    tokens = [f"rapid-token-{i:04d}" for i in range(20)]
    last = OLD
    for t in tokens:
        g.rotate(t, presented=last)
        reader.check(Req(t))  # at once, however fast the rotations come
        last = t  # at once, however fast the rotations come


def test_the_lifetime_is_absolute_and_shared(tmp_path):
    now = [1_000_000.0]
    clock = lambda: now[0]  # noqa: E731
    first = TokenGuard(OLD, lifetime_s=60, clock=clock, shared=TokenRecord.in_dir(tmp_path))
    other = TokenGuard.attach(TokenRecord.in_dir(tmp_path), clock=clock)
    assert other.lifetime_s == 60 and other.expires_in_s() == pytest.approx(60)
    now[0] += 59.9
    other.check(Req(OLD))
    now[0] += 0.1
    assert refused(other, OLD) == "the bearer token has expired (lifetime 60 s); restart the service with a new token"
    assert refused(first, OLD).startswith("the bearer token has expired")
    new = other.rotate(presented=OLD)  # a rotation issues a token with the full lifetime again, for all
    first.check(Req(new))
    assert first.expires_in_s() == pytest.approx(60)


def test_the_estop_listener_refuses_an_expired_token_of_the_record(tmp_path):
    import time

    rec = TokenRecord.in_dir(tmp_path)
    rec.create(TokenState(hashlib.sha256(OLD.encode()).digest(), time.time() - 1, 60.0))
    assert listener_auth(tmp_path).check(f"Bearer {OLD}") == (401, "the bearer token has expired; restart the service with a new token")


def test_an_unreadable_record_refuses_token_calls_and_names_the_file(tmp_path):
    TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))
    g = TokenGuard.attach(TokenRecord.in_dir(tmp_path))
    estop = listener_auth(tmp_path)
    rec = TokenRecord.in_dir(tmp_path)
    rec.path.write_text("{not json")
    detail = refused(g, OLD)
    assert str(rec.path) in detail and "cannot be read" in detail
    status, why = estop.check(f"Bearer {OLD}")
    assert status == 503 and str(rec.path) in why and "POST /api/estop" in why


def test_a_worker_without_a_record_does_not_start(tmp_path):
    from rig.errors import ConfigError

    with pytest.raises(ConfigError, match="no token record"):
        TokenGuard.attach(TokenRecord.in_dir(tmp_path))


def test_without_a_record_the_listener_keeps_the_hash_it_was_sent(tmp_path):
    """The layout of the tests' stack and `rig demo`: the hash travels over the channel."""
    from rig.protocol import wire

    estop = listener_auth(tmp_path)  # no token.json there
    assert estop.check(f"Bearer {OLD}")[0] == 503
    estop.set(wire.EstopAuth(sha256=hashlib.sha256(OLD.encode()).hexdigest(), expires_in_s=None))
    assert estop.check(f"Bearer {OLD}") is None


def test_a_worker_started_on_an_unreadable_record_refuses_token_calls_like_the_others(tmp_path):
    TokenGuard(OLD, shared=TokenRecord.in_dir(tmp_path))
    TokenRecord.in_dir(tmp_path).path.write_text("garbage")
    g = TokenGuard.attach(TokenRecord.in_dir(tmp_path))  # a worker restarted now still serves the reads
    assert "cannot be read" in refused(g, OLD)
    TokenRecord.in_dir(tmp_path).create(TokenState(hashlib.sha256(OLD.encode()).digest(), None, None))
    g.check(Req(OLD))  # a good record again: accepted
