"""Hostile and careless clients (issue 15): each attack of the issue against the real service
over TCP, and what it must get back. docs/reliability.md, "Hostile and careless clients", lists
them with the commands that reproduce them.

The connection flood (item 5) is tests/integration/test_hostile_connections.py; the attacks that need a
browser (a foreign page, framing, the CSP, /docs) are tests/browser/test_hostile_browser.py.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time

import pytest

from rig.auth.token_guard import TokenGuard
from rig.errors import ConfigError
from rig.store import Store
from rig.store.folders import export_sweep
from rig.protocol.request import MAX_POINTS, SweepRequest, SweepRequestError
from tests.stack import TOKEN, rig_stack

pytestmark = pytest.mark.timeout(300)

SWEEP = "/api/sweeps"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with rig_stack(tmp_path_factory.mktemp("hostile"), service_settings={"body_timeout_s": 1.0}) as st:
        sid = st.post(SWEEP, {"frequencies_hz": [50], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        (st.tmp / "sweeps").mkdir()  # the import root (export_root)
        yield st


def raw_post(stack, path, body: bytes | str, headers=None, auth=True):
    body = body.encode() if isinstance(body, str) else body
    h = {"Content-Type": "application/json", **(stack.auth if auth else {}), **(headers or {})}
    return stack.http.post(path, content=body, headers=h)


def assert_4xx_with_message(r, code=None, needle=None):
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
    if code is not None:
        assert r.status_code == code, (r.status_code, r.text[:300])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail.strip() and "\n" not in detail
    if needle is not None:
        assert needle in detail, detail


def estop_active(stack) -> bool:
    """The PLC's own view: the emulated program latches the e-stop word in its next cycle."""
    stack.emulator.wait_cycles(3)
    return bool(stack.emulator.program.estop_active)


def clear_estop(stack):
    r = stack.post("/api/reset")
    assert r.status_code == 200, r.text
    assert not estop_active(stack)


# ---------------------------------------------------------------- 1. the error path is total


@pytest.mark.parametrize("body,field", [
    ('{"frequencies_hz": [NaN], "commands_pct": [50]}', "frequencies_hz.0"),
    ('{"frequencies_hz": [Infinity], "commands_pct": [50]}', "frequencies_hz.0"),
    ('{"frequencies_hz": [50], "commands_pct": [-Infinity]}', "commands_pct.0"),
    ('{"frequencies_hz": [1e999], "commands_pct": [50]}', "frequencies_hz.0"),
    ('{"frequencies_hz": [50], "commands_pct": [50], "periods": 1e400}', "periods"),
    ('{"frequencies_hz": [50], "commands_pct": [50], "periods": NaN}', "periods"),
])
def test_non_finite_numbers_get_422_naming_the_field(stack, body, field):
    r = raw_post(stack, SWEEP, body)
    assert_4xx_with_message(r, 422, field)
    assert stack.rig.runner.active_id is None


def test_a_mistyped_field_is_named_with_the_field_meant(stack):
    r = raw_post(stack, SWEEP, '{"frequency_hz": [20], "commands_pct": [50]}')
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith("unknown field frequency_hz; did you mean frequencies_hz?"), r.json()
    assert stack.rig.runner.active_id is None


@pytest.mark.parametrize("path,body,field", [
    (SWEEP, '{"frequencies_hz": [50], "commands_pct": [50], "label": "\\ud83d"}', "label"),
    (SWEEP, '{"frequencies_hz": [50], "commands_pct": [50], "label": "ok \\udfff end"}', "label"),
    ("/api/sweeps/import", '{"folder": "\\ud800"}', "folder"),
    ("/api/token/rotate", '{"token": "abcdefgh\\ud800"}', "token"),
])
def test_lone_surrogates_get_422(stack, path, body, field):
    r = raw_post(stack, path, body)
    assert_4xx_with_message(r, 422, field)


def test_a_100_by_100_grid_is_a_422_not_a_500(stack):
    body = {"frequencies_hz": [0.5 + 1.5 * i for i in range(100)], "commands_pct": [1.0 + i * 0.99 for i in range(100)]}
    r = stack.post(SWEEP, body)
    assert_4xx_with_message(r, 422, f"10000 points exceed the limit of {MAX_POINTS}")
    # and a request that skipped validation still fails as a RigError (422), not a bare ValueError (500)
    with pytest.raises(SweepRequestError):
        SweepRequest.model_construct(**body, periods=8, label="").points()


def test_a_500_character_folder_name_is_a_422(stack):
    r = stack.post("/api/sweeps/import", {"folder": "x" * 500})
    assert_4xx_with_message(r, 422, "not a usable folder name: File name too long")
    assert "x" * 100 not in r.json()["detail"]  # the name is quoted, but cut short


@pytest.mark.parametrize("last_id", ["²", "١٢", "9" * 5000, "-1", "1e3", "x", "12345678901234567890123"])
def test_odd_last_event_ids_are_ignored_not_a_500(stack, last_id):
    try:
        raw = last_id.encode("latin-1")  # '²' as the one byte 0xB2: Starlette decodes it back to '²'
    except UnicodeEncodeError:
        raw = last_id.encode("utf-8")
    with stack.http.stream("GET", "/api/events", headers={"Last-Event-ID": raw}) as r:
        assert r.status_code == 200
        first = next(r.iter_text())
        assert first.startswith("retry:")


@pytest.mark.parametrize("after", ["9" * 5000, "²", "-1", "1e999"])
def test_odd_after_queries_get_422(stack, after):
    r = stack.http.get("/api/events", params={"after": after})
    assert_4xx_with_message(r, 422, "after")


def test_a_plain_last_event_id_still_resumes(stack):
    last = stack.service.bus.last_id
    assert last >= 2
    with stack.http.stream("GET", "/api/events", headers={"Last-Event-ID": str(last - 1)}) as r:
        text = ""
        for chunk in r.iter_text():
            text += chunk
            if f"id: {last}\n" in text:
                break
    assert f"id: {last}\n" in text and f"id: {last - 1}\n" not in text


# ---------------------------------------------------------------- 2. token rotation cannot lock out


@pytest.mark.parametrize("new", [" padded-token-1 ", "padded-token-1 ", "\tpadded-token-1", "token with spaces",
                                 "tökenüber-ff-ψ-1234", "token-ÿ-latin1-only", "token\x7f-delete-char"])
def test_rotation_to_an_unusable_token_is_refused_and_the_old_one_stays(stack, new):
    r = stack.post("/api/token/rotate", {"token": new})
    assert_4xx_with_message(r, 422, "the old one stays valid")
    assert new.strip() not in r.text  # the token is never echoed
    assert stack.post("/api/reset").status_code == 200  # the old token still works


def test_a_token_is_compared_byte_for_byte(stack):
    # a header byte above 0x7F (Latin-1 in Starlette) is compared as the byte it is: wrong, not a 500
    r = stack.http.post("/api/reset", headers={"Authorization": "Bearer tökentoken1".encode("latin-1")})
    assert_4xx_with_message(r, 401, "wrong")
    r = stack.http.post("/api/reset", headers={"Authorization": f"Bearer {TOKEN}\x7f".encode("latin-1")})
    assert_4xx_with_message(r, 401, "wrong")
    r = stack.http.post("/api/reset", headers={"Authorization": f"Bearer  {TOKEN}"})  # two spaces after the scheme
    assert r.status_code == 200


def test_the_first_token_is_checked_as_strictly():
    for bad in (" padded-token-1 ", "token-with-newline\n", "tökenüber-ff-ψ-1234", "short"):
        with pytest.raises(ConfigError) as exc:
            TokenGuard(bad)
        assert "not usable" in str(exc.value) and bad.strip() not in str(exc.value)
    guard = TokenGuard("a-good-token-123")
    assert guard.rotate("Another_Good~Token!") == "Another_Good~Token!"


# ---------------------------------------------------------------- 3. strict numbers


@pytest.mark.parametrize("body,field", [
    ({"frequencies_hz": [True], "commands_pct": [50]}, "frequencies_hz.0"),
    ({"frequencies_hz": ["20"], "commands_pct": [50]}, "frequencies_hz.0"),
    ({"frequencies_hz": [20], "commands_pct": [False]}, "commands_pct.0"),
    ({"frequencies_hz": [20], "commands_pct": ["50.0"]}, "commands_pct.0"),
    ({"frequencies_hz": [20], "commands_pct": [50], "periods": True}, "periods"),
    ({"frequencies_hz": [20], "commands_pct": [50], "periods": "8"}, "periods"),
    ({"frequencies_hz": [20], "commands_pct": [50], "periods": 8.5}, "periods"),
])
def test_booleans_and_numeric_strings_are_no_numbers(stack, body, field):
    n = len(stack.service.store.list_sweeps())
    r = stack.post(SWEEP, body)
    assert_4xx_with_message(r, 422, field)
    assert len(stack.service.store.list_sweeps()) == n  # nothing stored


def test_json_integers_are_still_numbers():
    req = SweepRequest.model_validate_json('{"frequencies_hz": [20, 30.5], "commands_pct": [50], "periods": 8}')
    assert req.frequencies_hz == [20.0, 30.5] and req.periods == 8


# ---------------------------------------------------------------- 4. nothing stands in front of the e-stop


def test_estop_with_a_10_mb_body_still_stops(stack):
    assert not estop_active(stack)
    r = raw_post(stack, "/api/estop", b"x" * 10_000_000, auth=False)
    assert r.status_code == 200 and r.json()["estop"] is True, r.text[:300]
    assert estop_active(stack)
    clear_estop(stack)


@pytest.mark.parametrize("headers,body", [
    ({"Authorization": "Bearer wrong-token-xyz"}, b"{}"),
    ({"Content-Type": "application/json"}, b"{not json"),
    ({"Content-Type": "text/plain", "Host": "evil.example:1"}, b"\xff\xfe"),  # no Origin: not a browser page
])
def test_estop_ignores_token_parse_and_host(stack, headers, body):
    r = stack.http.post("/api/estop", content=body, headers=headers)
    assert r.status_code == 200, r.text
    assert estop_active(stack)
    clear_estop(stack)


def test_estop_acts_before_its_body_has_arrived(stack):
    """A 10 MB Content-Length, and only 10 bytes sent: the PLC is e-stopped, and the answer comes, at once."""
    port = stack.settings.service.port
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(f"POST /api/estop HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: 10000000\r\n"
                  "Content-Type: application/json\r\n\r\n0123456789".encode())
        t0 = time.monotonic()
        reply = s.recv(4096)
        took = time.monotonic() - t0
    assert reply.startswith(b"HTTP/1.1 200"), reply[:200]
    assert took < 5.0, took
    assert estop_active(stack)
    clear_estop(stack)


def test_a_body_that_never_ends_gets_408(stack):
    port = stack.settings.service.port
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(f"POST /api/reset HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: 100\r\n"
                  f"Authorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\n\r\n{{".encode())
        t0 = time.monotonic()
        reply = b""
        while b"did not arrive" not in reply and time.monotonic() - t0 < 10:
            chunk = s.recv(4096)
            if not chunk:
                break
            reply += chunk
        took = time.monotonic() - t0
    assert reply.startswith(b"HTTP/1.1 408") and b"did not arrive within 1 s" in reply, reply[:300]
    assert 0.9 < took < 5.0, took


def test_a_content_length_of_5000_digits_is_a_4xx(stack):
    port = stack.settings.service.port
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(f"POST /api/reset HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: {'9' * 5000}\r\n\r\n".encode())
        reply = s.recv(4096)
    assert reply[:12] in (b"HTTP/1.1 400", b"HTTP/1.1 413"), reply[:300]


# ---------------------------------------------------------------- 9. cross-origin and the Host


def test_a_foreign_origin_cannot_estop(stack):
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{stack.settings.service.port + 1}",
                   f"http://127.0.0.1.evil.example:{stack.settings.service.port}"):
        # what a no-cors fetch of another site's page sends: a simple POST with that Origin
        r = stack.http.post("/api/estop", content=b"", headers={"Origin": origin, "Content-Type": "text/plain"})
        assert_4xx_with_message(r, 403, "may not e-stop")
        assert not estop_active(stack), origin


def test_an_origin_with_unicode_digits_in_its_port_is_foreign_not_a_crash():
    from rig.auth.origins import host_port

    assert host_port("127.0.0.1:8080", 80) == "127.0.0.1:8080"
    for netloc in ("127.0.0.1:\u00b2", "127.0.0.1:8\u00b9", "127.0.0.1:\u0668\u0660", "127.0.0.1:" + "9" * 5000):
        assert host_port(netloc, 8080) is None, netloc  # '²' passes str.isdigit and then breaks int()


def test_the_dashboards_own_origin_can_estop(stack):
    port = stack.settings.service.port
    for origin in (f"http://127.0.0.1:{port}",):
        r = stack.http.post("/api/estop", headers={"Origin": origin})
        assert r.status_code == 200, r.text
        assert estop_active(stack)
        clear_estop(stack)


def test_a_foreign_origin_cannot_call_anything_that_changes_state(stack):
    n = len(stack.service.store.list_sweeps())
    for path, body in [(SWEEP, {"frequencies_hz": [50], "commands_pct": [60], "periods": 6}), ("/api/reset", None),
                       ("/api/token/rotate", {}), ("/api/sweeps/1/diagnose", None), ("/api/sweeps/1/abort", None)]:
        r = stack.http.post(path, json=body, headers={**stack.auth, "Origin": "http://evil.example"})
        assert_4xx_with_message(r, 403, "may not call POST")
    assert len(stack.service.store.list_sweeps()) == n
    assert stack.post("/api/reset").status_code == 200  # the token was not rotated


def test_a_foreign_host_is_refused_against_dns_rebinding(stack):
    port = stack.settings.service.port
    for host in (f"evil.example:{port}", "evil.example", f"127.0.0.1:{port + 1}", "", f"127.0.0.1:{port}@evil"):
        r = stack.http.get("/api/sweeps", headers={"Host": host})
        assert_4xx_with_message(r, 400, "DNS rebinding")
    for host in (f"127.0.0.1:{port}",):
        assert stack.http.get("/api/sweeps", headers={"Host": host}).status_code == 200
    # issue 25.3: `localhost` (which Chromium sends to [::1] first, where this service does not
    # listen and any local user may) and [::1] are not names of a service bound to 127.0.0.1
    for host in (f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}"):
        assert_4xx_with_message(stack.http.get("/api/sweeps", headers={"Host": host}), 400, "DNS rebinding")


def test_allowed_hosts_from_the_config_are_honoured(tmp_path):
    from rig.auth.origins import allowed_hosts, origin_allowed
    from rig.settings import ServiceSettings

    s = ServiceSettings(port=8000, allowed_hosts=["rig-pc", "rig-pc.lab:8443", "[fe80::1]"])
    hosts = allowed_hosts(s)
    assert {"rig-pc:8000", "rig-pc.lab:8443", "[fe80::1]:8000", "127.0.0.1:8000"} <= hosts
    assert "localhost:8000" not in hosts and "[::1]:8000" not in hosts  # issue 25.3
    assert origin_allowed("http://rig-pc:8000", hosts) and origin_allowed("https://rig-pc.lab:8443", hosts)
    assert not origin_allowed("http://rig-pc:8001", hosts) and not origin_allowed("null", hosts)
    assert not origin_allowed("http://rig-pc:8000/path", hosts) and not origin_allowed("ftp://rig-pc:8000", hosts)
    with pytest.raises(Exception) as exc:
        ServiceSettings(allowed_hosts=["http://x/"])
    assert "no host name" in str(exc.value)


@pytest.mark.parametrize("path", ["/", "/api/health", "/docs", "/static/app.js", "/api/sweeps/999999"])
def test_every_answer_forbids_framing_and_carries_a_csp(stack, path):
    r = stack.http.get(path)
    assert r.headers["x-frame-options"] == "DENY"
    csp = r.headers["content-security-policy"]
    assert "frame-ancestors 'none'" in csp and "default-src 'self'" in csp
    script_src = next(d for d in csp.split(";") if d.strip().startswith("script-src")).split()[1:]
    assert "'unsafe-inline'" not in script_src and "'unsafe-eval'" not in script_src
    assert r.headers["x-content-type-options"] == "nosniff"


# ---------------------------------------------------------------- 8. /docs offline


def test_docs_reference_no_external_host(stack):
    import re

    r = stack.http.get("/docs")
    assert r.status_code == 200
    refs = re.findall(r"""(?:src|href|url)\s*[=:]\s*['"]([^'"]+)['"]""", r.text)
    assert len(refs) >= 3, refs
    for ref in refs:
        assert ref.startswith("/") and not ref.startswith("//"), f"/docs loads {ref!r} from outside the service"
        assert stack.http.get(ref).status_code == 200, ref
    assert "http://" not in r.text and "https://" not in r.text
    assert stack.http.get("/redoc").status_code == 404  # ReDoc would need a CDN


# ---------------------------------------------------------------- 12. hard links are refused


@pytest.fixture(scope="module")
def root(stack, tmp_path_factory):
    root = stack.tmp / "sweeps"
    root.mkdir(exist_ok=True)
    store = Store(stack.settings.service.database)
    try:
        export_sweep(store, 1, root / "good")
        outside = tmp_path_factory.mktemp("outside_root")
        export_sweep(store, 1, outside / "other")
    finally:
        store.close()
    return root, outside / "other"


def test_import_of_a_plain_folder_still_works(stack, root):
    r = stack.post("/api/sweeps/import", {"folder": "good"})
    assert r.status_code == 201, r.text


def test_a_hard_linked_file_is_refused_and_its_content_never_echoed(stack, root):
    root_dir, outside = root
    secret = outside.parent / "secret.txt"
    secret.write_text("TOP-SECRET first line of a file outside the root\nmore\n")
    folder = root_dir / "trojan_hardlink"
    shutil.copytree(root_dir / "good", folder)
    victim = sorted(p for p in folder.iterdir() if p.name != "sweep.csv")[0]
    victim.unlink()
    os.link(secret, victim)  # same file system: tmp
    n = len(stack.service.store.list_sweeps())
    r = stack.post("/api/sweeps/import", {"folder": "trojan_hardlink"})
    assert_4xx_with_message(r, 403, "hard links")
    assert "TOP-SECRET" not in r.text
    assert len(stack.service.store.list_sweeps()) == n


def test_a_hard_linked_valid_export_is_refused_too(stack, root):
    root_dir, outside = root
    folder = root_dir / "hardlinked_valid"
    shutil.copytree(root_dir / "good", folder)
    victim = sorted(p for p in folder.iterdir() if p.name != "sweep.csv")[0]
    victim.unlink()
    os.link(outside / victim.name, victim)
    r = stack.post("/api/sweeps/import", {"folder": "hardlinked_valid"})
    assert_4xx_with_message(r, 403, "hard links")


def test_a_manifest_hard_link_is_refused(stack, root):
    root_dir, outside = root
    folder = root_dir / "hardlinked_manifest"
    shutil.copytree(root_dir / "good", folder)
    (folder / "sweep.csv").unlink()
    os.link(outside / "sweep.csv", folder / "sweep.csv")
    r = stack.post("/api/sweeps/import", {"folder": "hardlinked_manifest"})
    assert_4xx_with_message(r, 403, "hard links")


def test_a_dangling_symlink_is_a_422(stack, root):
    root_dir, _ = root
    folder = root_dir / "dangling"
    shutil.copytree(root_dir / "good", folder)
    (folder / "extra.txt").symlink_to(folder / "does-not-exist")
    r = stack.post("/api/sweeps/import", {"folder": "dangling"})
    assert_4xx_with_message(r, 422, "cannot be resolved")


def test_error_bodies_are_always_json_writable():
    from rig.api.errors import json_safe

    weird = {"a": float("nan"), "b": [float("inf"), "\ud83d", b"\xff"], "c": 10**5000, "d": "x" * 10_000}
    text = json.dumps(json_safe(weird), allow_nan=False, ensure_ascii=False)
    text.encode("utf-8")
    assert "nan" in text and "\\ud83d" in text and len(text) < 2000
