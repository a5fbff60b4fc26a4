"""The unit tier's rule, enforced: a test under tests/unit opens no network socket, starts no
process and does not sleep. Each of these raises ``TierViolation`` during a unit test, and the
test fails even where the code under test swallows the error. Such a test belongs in
tests/integration (tests/README.md).

What counts: binding, listening on or connecting a socket (any family: TCP, UDP, unix), which
rules out servers, clients and the emulated PLC; starting a process (subprocess, fork, spawn,
multiprocessing, os.system); ``time.sleep`` of more than 0 s. In-process stand-ins stay allowed:
FastAPI's TestClient (ASGI calls, no socket), an unconnected ``socket.socketpair`` (asyncio's
own wake-up pipe), threads, ``time.sleep(0)``.

Threads that were running before the test began (a server left by an integration test on the
same xdist worker, finishing its shutdown) are left alone: only the test's own thread and the
threads it starts are held to the rule. A limit of that: work a test hands to a thread pool
started before it (distributed's event loop, once some earlier test started it) is not watched.
tests/unit/test_unit_tier_rule.py checks the rule itself.
"""

from __future__ import annotations

import multiprocessing.process
import os
import socket
import subprocess
import threading
import time

import pytest


class TierViolation(BaseException):
    """Raised by a forbidden call in a unit test. A BaseException, so that ``except Exception``
    or ``except OSError`` in the code under test cannot hide it."""


def _forbid(monkeypatch, seen: list[str], before: set[int], target, name: str, what: str, allowed=None):
    original = getattr(target, name)

    def guard(*args, **kwargs):
        if threading.get_ident() not in before and not (allowed and allowed(*args, **kwargs)):
            seen.append(what)
            raise TierViolation(f"a unit test may not {what}; move the test to tests/integration")
        return original(*args, **kwargs)

    monkeypatch.setattr(target, name, guard)


def _zero_sleep(secs=0, *_a, **_k) -> bool:
    return secs == 0


@pytest.fixture(autouse=True)
def _unit_tier_rule(monkeypatch):
    seen: list[str] = []
    before = {t.ident for t in threading.enumerate() if t is not threading.current_thread()}
    for name in ("bind", "listen", "connect", "connect_ex"):
        _forbid(monkeypatch, seen, before, socket.socket, name, f"{name} a socket")
    _forbid(monkeypatch, seen, before, subprocess.Popen, "__init__", "start a subprocess")
    for name in ("fork", "forkpty", "posix_spawn", "posix_spawnp", "system"):
        if hasattr(os, name):
            _forbid(monkeypatch, seen, before, os, name, f"start a process (os.{name})")
    _forbid(monkeypatch, seen, before, multiprocessing.process.BaseProcess, "start", "start a process (multiprocessing)")
    _forbid(monkeypatch, seen, before, time, "sleep", "sleep", allowed=_zero_sleep)
    yield seen  # what was refused; tests/unit/test_unit_tier_rule.py reads and clears it
    if seen:
        pytest.fail(f"this unit test tried to {', '.join(dict.fromkeys(seen))}: it belongs in tests/integration",
                    pytrace=False)
