"""The e-stop listener's request heads (rig.sweep.estop_http), over a raw socket: what a
well-formed head gets, and the clear 400 that a malformed or ambiguous one gets, with no
e-stop written for it. The listener stands alone here, its PLC write a counter."""

from __future__ import annotations

import socket

import pytest

from rig.protocol import wire
from rig.auth.listener import token_sha256
from rig.sweep.estop_http import MAX_HEAD_BYTES, EstopListener

TOKEN = "parsing-token-1"


@pytest.fixture
def listener():
    acts: list[int] = []

    def act():
        acts.append(1)
        return wire.EstopResult(estop=True, aborted_sweep=None)

    lst = EstopListener("127.0.0.1", 0, act, lambda result: None, frozenset({"127.0.0.1:8000"}))
    lst.auth.set(wire.EstopAuth(sha256=token_sha256(TOKEN), expires_in_s=None))
    lst.start()
    try:
        yield lst, acts
    finally:
        lst.close()


def send(listener, raw: bytes) -> tuple[int, bytes]:
    lst, _ = listener
    with socket.create_connection(("127.0.0.1", lst.port), timeout=10) as s:
        s.sendall(raw)
        answer = b""
        while chunk := s.recv(4096):
            answer += chunk
    status = int(answer.split(b" ", 2)[1])
    return status, answer.split(b"\r\n\r\n", 1)[1]


AUTH = f"Authorization: Bearer {TOKEN}\r\n".encode()


def test_a_well_formed_press_is_served(listener):
    status, body = send(listener, b"POST /estop HTTP/1.1\r\nHost: 127.0.0.1\r\n" + AUTH + b"Content-Length: 0\r\n\r\n")
    assert status == 200 and b'"estop": true' in body and listener[1] == [1]
    status, _ = send(listener, b"POST /estop HTTP/1.0\r\n" + AUTH + b"\r\n")  # HTTP/1.0 needs no Host
    assert status == 200 and listener[1] == [1, 1]


@pytest.mark.parametrize("raw, words", [
    (b"POST /estop\r\nHost: x\r\n\r\n", b"not a valid HTTP/1.x request head"),
    (b"POST /estop HTTP/1.1\r\n" + AUTH + b"\r\n", b"Host"),  # HTTP/1.1 without Host
    (b"POST /estop HTTP/1.1\r\nHost: x\r\nBad Header: y\r\n" + AUTH + b"\r\n", b"not a valid HTTP/1.x request head"),
    (b"POST /estop HTTP/1.1\r\nHost: x\r\n" + AUTH + b"Authorization: Bearer other-token-2\r\n\r\n",
     b"Authorization header is sent twice"),
    (b"POST /estop HTTP/1.1\r\nHost: x\r\nOrigin: http://127.0.0.1:8000\r\nOrigin: http://evil.example\r\n" + AUTH + b"\r\n",
     b"Origin header is sent twice"),
    (b"POST /estop HTTP/1.1\r\nHost: x\r\nX-Pad: " + b"a" * (MAX_HEAD_BYTES + 100) + b"\r\n" + AUTH + b"\r\n",
     b"longer than"),
])
def test_a_malformed_or_ambiguous_head_is_refused_and_writes_nothing(listener, raw, words):
    status, body = send(listener, raw)
    assert status == 400 and words in body, body
    assert listener[1] == []
