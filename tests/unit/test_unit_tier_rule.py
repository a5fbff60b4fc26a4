"""The unit tier's rule (tests/unit/conftest.py) refuses what it says, in the test's thread and in
threads the test starts, and lets the in-process stand-ins through."""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import re
import socket
import subprocess
import sys
import threading
import time

import pytest

from tests.unit.conftest import TierViolation


@pytest.mark.parametrize("what,call", [
    ("bind a socket", lambda: socket.socket().bind(("127.0.0.1", 0))),
    ("connect a socket", lambda: socket.create_connection(("127.0.0.1", 9), timeout=0.1)),
    ("listen a socket", lambda: socket.socket().listen()),
    ("start a subprocess", lambda: subprocess.run([sys.executable, "-c", "pass"])),
    ("start a process (os.fork)", lambda: os.fork()),
    ("start a process (multiprocessing)", lambda: multiprocessing.Process(target=print).start()),
    ("sleep", lambda: time.sleep(0.01)),
])
def test_each_forbidden_call_raises_and_is_recorded(_unit_tier_rule, what, call):
    with pytest.raises(TierViolation, match=re.escape(f"may not {what};")):
        call()
    assert _unit_tier_rule == [what]
    _unit_tier_rule.clear()  # this test meant it


def test_a_violation_that_the_code_swallows_is_still_recorded(_unit_tier_rule):
    def careless():
        try:
            time.sleep(0.01)
        except BaseException:  # noqa: BLE001 - the point: code under test that hides everything
            pass

    t = threading.Thread(target=careless)  # a thread the test starts is held to the rule too
    t.start()
    t.join()
    assert _unit_tier_rule == ["sleep"]
    _unit_tier_rule.clear()


def test_the_in_process_stand_ins_are_allowed(_unit_tier_rule):
    a, b = socket.socketpair()  # asyncio's own wake-up pipe is one
    with a, b:
        a.sendall(b"x")
        assert b.recv(1) == b"x"
    assert asyncio.run(asyncio.sleep(0, result=7)) == 7
    time.sleep(0)
    assert _unit_tier_rule == []
