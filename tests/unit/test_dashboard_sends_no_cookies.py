"""The dashboard never sends cookies with the requests it makes itself.

The API authenticates by bearer token alone, and any page served from this host (any port:
cookies ignore ports) can set cookies for it; about 156 KB of them made every request over the
service's request-head limit, so the dashboard's E-STOP and health answered 400. Each ``fetch`` in
the static scripts therefore says ``credentials: "omit"``. ``EventSource`` cannot omit cookies: the
one stream (``/api/events``) is the only other request a script opens, and this test holds it to
that (docs/reliability.md, "Cookies").
"""

from __future__ import annotations

import re
from pathlib import Path

import rig.dashboard

STATIC = Path(rig.dashboard.__file__).parent / "static"
SCRIPTS = sorted(STATIC.glob("*.js"))


def _calls(source: str, name: str) -> list[str]:
    """The argument text of every ``name(...)`` call, brackets matched, strings and template
    literals skipped (a ``)`` inside a string does not end the call)."""
    found = []
    for m in re.finditer(rf"(?<![\w.$]){re.escape(name)}\s*\(", source):
        depth, i, quote = 1, m.end(), None
        while depth:
            ch = source[i]
            if quote:
                if ch == "\\":
                    i += 1
                elif ch == quote:
                    quote = None
            elif ch in "\"'`":
                quote = ch
            elif ch in "([{":
                depth += 1
            elif ch in ")]}":
                depth -= 1
            i += 1
        found.append(source[m.end():i - 1])
    return found


def test_the_dashboard_has_scripts_and_they_make_requests():
    names = {p.name for p in SCRIPTS}
    assert {"app.js", "models.js"} <= names
    assert sum(len(_calls(p.read_text(), "fetch")) for p in SCRIPTS) >= 3


def test_every_fetch_omits_cookies():
    missing = [f"{p.name}: fetch({args[:80]}...)" for p in SCRIPTS for args in _calls(p.read_text(), "fetch")
               if not re.search(r"""credentials\s*:\s*["']omit["']""", args)]
    assert not missing, "fetch without credentials: \"omit\":\n" + "\n".join(missing)


def test_no_other_way_of_making_a_request_and_one_event_stream():
    for p in SCRIPTS:
        src = p.read_text()
        for api in ("XMLHttpRequest", "sendBeacon", "WebSocket", "$.ajax", "axios"):
            assert api not in src, f"{p.name} uses {api}, which would send the host's cookies"
    streams = [(p.name, args) for p in SCRIPTS for args in _calls(p.read_text(), "new EventSource")]
    assert streams == [("app.js", '"/api/events"')]


def test_the_scan_finds_a_fetch_without_the_option():
    src = 'fetch(`/x/${a("y)")}`, { method: "POST" }); fetch("/z", { credentials: "omit" })'
    assert _calls(src, "fetch") == ['`/x/${a("y)")}`, { method: "POST" }', '"/z", { credentials: "omit" }']
