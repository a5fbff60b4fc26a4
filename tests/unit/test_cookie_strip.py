"""The request heads' Cookie lines are dropped before h11 buffers them (rig.api.connections.CookieStrip).

Any page on 127.0.0.1 can set about 156 KB of cookies that the browser then sends with every
request it makes to the dashboard's host of its own accord (the page, its scripts, the event
stream); that head was over ``max_header_bytes`` and h11 answered 400 before any guard ran.
Here: the filter drops exactly the Cookie lines, however the bytes are split, and what is left
parses in h11 under the service's limit.
"""

from __future__ import annotations

import random

import h11
import pytest

from rig.api.connections import CookieStrip
from rig.settings import ServiceSettings

BOMB = b"; ".join(b"c%03d=%s" % (i, b"x" * 4000) for i in range(39))  # 156 KB, as a browser would send it
assert len(BOMB) > 150_000


def head(*headers: bytes, body: bytes = b"") -> bytes:
    return b"POST /api/estop HTTP/1.1\r\n" + b"".join(h + b"\r\n" for h in headers) + b"\r\n" + body


def through(data: bytes, sizes=()) -> bytes:
    strip, out, i = CookieStrip(), b"", 0
    for k in sizes:
        out += strip.feed(data[i:i + k])
        i += k
    return out + strip.feed(data[i:])


REQUEST = head(b"Host: 127.0.0.1:8000", b"Cookie: " + BOMB, b"cOoKiE: second=1", b"Cookie: folded=1",
               b"\t continued", b"Content-Length: 11", b"Cookie2: kept=1", body=b"Cookie: x=1")
EXPECTED = head(b"Host: 127.0.0.1:8000", b"Content-Length: 11", b"Cookie2: kept=1", body=b"Cookie: x=1")


def test_the_cookie_lines_and_their_folds_are_dropped_and_nothing_else():
    assert through(REQUEST) == EXPECTED


@pytest.mark.parametrize("seed", range(20))
def test_the_result_does_not_depend_on_how_the_bytes_arrive(seed):
    rnd = random.Random(seed)
    sizes = [rnd.choice([1, 2, 3, 6, 7, 8, 50, 4096]) for _ in range(400)]
    assert through(REQUEST, sizes) == EXPECTED


def test_byte_by_byte():
    assert through(REQUEST, [1] * len(REQUEST)) == EXPECTED


def test_the_request_line_and_bare_newlines_are_handled_as_h11_splits_lines():
    assert through(b"GET /cookie:x HTTP/1.1\nCookie: a=1\nHost: h\n\n") == b"GET /cookie:x HTTP/1.1\nHost: h\n\n"
    assert through(b"\r\nCookie: a=1\r\n") == b"\r\nCookie: a=1\r\n"  # no request line: left for h11 to refuse


def test_after_reset_the_next_head_is_filtered_again():
    strip = CookieStrip()
    assert strip.feed(head(b"Cookie: a=1", b"Host: h")) == head(b"Host: h") and strip.done
    assert strip.feed(b"Cookie: b") == b"Cookie: b"  # a body passes
    strip.reset()
    assert strip.feed(head(b"Cookie: a=1", b"Host: h")) == head(b"Host: h")
    assert strip.dropped == 2 * len(b"Cookie: a=1\r\n")


def test_what_is_left_of_a_cookie_bombed_head_parses_under_the_services_limit():
    limit = ServiceSettings().max_header_bytes
    bombed = head(b"Host: 127.0.0.1:8000", b"Cookie: " + BOMB, b"Content-Length: 2", body=b"{}")
    chunk = 65536  # what the event loop reads at most at once: the head arrives in parts
    before = h11.Connection(h11.SERVER, max_incomplete_event_size=limit)
    before.receive_data(bombed[:chunk])
    with pytest.raises(h11.RemoteProtocolError):  # incomplete and over the limit: the 400 the service answered
        before.next_event()
    after, strip = h11.Connection(h11.SERVER, max_incomplete_event_size=limit), CookieStrip()
    for i in range(0, len(bombed), chunk):
        part = strip.feed(bombed[i:i + chunk])
        if part:
            after.receive_data(part)
        req = after.next_event()
        if req is not h11.NEED_DATA:
            break
    assert isinstance(req, h11.Request) and req.target == b"/api/estop"
    assert [k for k, _ in req.headers] == [b"host", b"content-length"]
