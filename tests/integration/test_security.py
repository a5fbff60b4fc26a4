"""Bad input (issue 8): schemathesis against the service's own OpenAPI schema, the bearer token
(missing, wrong, rotated, expired, never logged), path roots for import, request body limits.

The fuzz target of the export parser is tests/unit/test_vibxpert_fuzz.py (hypothesis: arbitrary
bytes, valid headers with garbage, mutated valid files; only ExportFormatError; a deadline
per example so a hang fails)."""

from __future__ import annotations

import logging
import os
import shutil
import time

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from hypothesis import strategies as st_
from schemathesis import GenerationMode

from rig.auth.token_guard import TokenGuard
from rig.store import Store
from rig.store.folders import export_sweep
from tests.stack import TOKEN, rig_stack

pytestmark = pytest.mark.timeout(300)

EXAMPLES = 25  # per operation and generation mode: ~15 s for the whole schema on this machine


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    # schemathesis calls the app in-process with Host "testserver", which the Host guard must know
    with rig_stack(tmp_path_factory.mktemp("security"), service_settings={"allowed_hosts": ["testserver:80"]}) as st:
        # one finished sweep, so that ids 1.. exist for the GET/export/diagnose operations
        sid = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        yield st


# ---------------------------------------------------------------- schemathesis


def test_schemathesis_no_5xx_and_every_4xx_has_a_message(stack):
    schema = schemathesis.openapi.from_asgi("/openapi.json", stack.app)
    # The SSE stream never ends by design (tested in test_load/test_service); everything else
    # is fuzzed, the diagnosis included (sweep 1 has one frequency: a quick, explained 422).
    ops = [r.ok() for r in schema.get_all_operations()]
    ops = [op for op in ops if op.path != "/api/events"]
    assert len(ops) >= 14
    problems: list[str] = []
    calls = {"n": 0, "codes": set()}
    no_negative: list[str] = []

    for op in ops:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            strategy = op.as_strategy(generation_mode=mode)

            @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                      suppress_health_check=list(HealthCheck))
            @given(case=strategy, with_token=st_.booleans())
            def run(case, with_token):
                headers = {"Authorization": f"Bearer {TOKEN}"} if with_token else {}
                resp = case.call(headers=headers)
                calls["n"] += 1
                calls["codes"].add(resp.status_code)
                where = f"{case.method} {case.formatted_path} ({mode.name.lower()}, body {str(getattr(case, 'body', None))[:120]!r})"
                if resp.status_code >= 500 and resp.status_code not in (503, 507):
                    problems.append(f"{where}: {resp.status_code} {resp.text[:200]}")
                elif 400 <= resp.status_code < 600:
                    try:
                        detail = resp.json().get("detail")
                    except Exception:  # noqa: BLE001
                        detail = None
                    if not (isinstance(detail, str) and detail.strip()):
                        problems.append(f"{where}: {resp.status_code} without a message: {resp.text[:200]}")
                if resp.status_code in (503, 507):  # only a PLC or store outage may say 5xx; neither happens here
                    problems.append(f"{where}: {resp.status_code} {resp.text[:200]}")
                if op.path == "/api/token/rotate" and resp.status_code == 200:
                    stack.guard.rotate(TOKEN)  # keep the rest of the run authorised

            try:
                run()
            except Unsatisfiable:
                # NEGATIVE on an operation without parameters or body: there is no invalid input to make
                assert mode == GenerationMode.NEGATIVE, op.label
                no_negative.append(op.label)
    # the rig must still be in a usable state: clear any e-stop the fuzzing pressed, abort what it started
    active = stack.rig.runner.active_id
    if active is not None:
        stack.post(f"/api/sweeps/{active}/abort")
        stack.wait_state(active, {"aborted", "failed", "done"})
    print(f"schemathesis: {calls['n']} calls over {len(ops)} operations, status codes {sorted(calls['codes'])}; "
          f"no invalid input exists for {no_negative}")
    assert not problems, f"{len(problems)} problems, first ones:\n" + "\n".join(problems[:15])
    assert calls["n"] >= len(ops) * 2 * 5
    assert {200, 401, 404, 422} <= calls["codes"]


# ---------------------------------------------------------------- the token


def test_no_token_wrong_token_and_wrong_scheme_are_refused(stack):
    body = {"frequencies_hz": [50], "commands_pct": [60]}
    for headers, needle in [
        ({}, "needs 'Authorization: Bearer <token>'"),
        ({"Authorization": "Bearer wrong-token-123456"}, "wrong"),
        ({"Authorization": f"Basic {TOKEN}"}, "needs 'Authorization: Bearer"),
        ({"Authorization": "Bearer"}, "needs 'Authorization: Bearer"),
        ({"Authorization": f"Bearer {TOKEN}x"}, "wrong"),
        ({"Authorization": f"Bearer {TOKEN[:-1]}"}, "wrong"),
    ]:
        for path in ("/api/sweeps", "/api/reset", "/api/sweeps/1/abort", "/api/token/rotate", "/api/sweeps/import"):
            r = stack.http.post(path, json=body if path == "/api/sweeps" else {"folder": "x"}, headers=headers)
            assert r.status_code == 401, (path, headers, r.text)
            assert needle in r.json()["detail"] and r.headers["www-authenticate"].startswith("Bearer")
    assert stack.rig.runner.active_id is None


def test_rotated_token_is_refused_and_the_new_one_works(stack, caplog):
    caplog.set_level(logging.DEBUG)
    r = stack.post("/api/token/rotate", {})
    assert r.status_code == 200
    new = r.json()["token"]
    assert len(new) >= 20 and new != TOKEN and r.json()["expires_in_s"] is None
    try:
        assert stack.post("/api/reset").status_code == 401  # the old token, rotated away
        r = stack.http.post("/api/reset", headers={"Authorization": f"Bearer {new}"})
        assert r.status_code == 200, r.text
        # rotating to a chosen token; too short is refused with a message
        r = stack.http.post("/api/token/rotate", json={"token": "short"}, headers={"Authorization": f"Bearer {new}"})
        assert r.status_code == 422 and "token" in r.json()["detail"]
    finally:
        r = stack.http.post("/api/token/rotate", json={"token": TOKEN}, headers={"Authorization": f"Bearer {new}"})
        assert r.status_code == 200
    assert stack.post("/api/reset").status_code == 200
    logged = "\n".join(rec.getMessage() for rec in caplog.records)
    assert "rotated" in logged and new not in logged and TOKEN not in logged


def test_token_expires_after_its_lifetime():
    now = [1000.0]
    guard = TokenGuard("a-token-of-some-length", lifetime_s=60, clock=lambda: now[0])

    class Req:
        def __init__(self, token):
            self.headers = {"authorization": f"Bearer {token}"}

    guard.check(Req("a-token-of-some-length"))
    now[0] += 59.9
    guard.check(Req("a-token-of-some-length"))
    assert guard.expires_in_s() == pytest.approx(0.1)
    now[0] += 0.1
    with pytest.raises(Exception) as exc:
        guard.check(Req("a-token-of-some-length"))
    assert exc.value.status_code == 401 and "expired" in exc.value.detail
    assert "a-token-of-some-length" not in exc.value.detail
    # rotation issues a new token with a fresh lifetime; the old one stays refused
    new = guard.rotate()
    guard.check(Req(new))
    with pytest.raises(Exception) as exc:
        guard.check(Req("a-token-of-some-length"))
    assert "wrong" in exc.value.detail
    assert TokenGuard("a-token-of-some-length", lifetime_s=0).expires_in_s() is None  # 0 = never


def test_expired_token_is_refused_by_the_service(tmp_path):
    now = [0.0]  # the guard's clock: the lifetime must not run out while a busy machine starts the stack
    with rig_stack(tmp_path, token_lifetime_s=1.5, token_clock=lambda: now[0]) as st:
        r = st.post("/api/token/rotate", {"token": TOKEN})
        assert r.status_code == 200 and r.json()["expires_in_s"] == 1.5
        now[0] += 1.4
        assert st.post("/api/reset").status_code != 401  # not yet expired
        now[0] += 0.2
        r = st.post("/api/reset")
        assert r.status_code == 401 and "expired" in r.json()["detail"] and TOKEN not in r.text
        assert st.http.post("/api/estop").status_code == 200  # the e-stop needs no token, ever


def test_the_token_is_never_logged(tmp_path):
    """``rig serve`` at INFO: starting, refusing a wrong token, rotating: the token is nowhere in its output."""
    import subprocess
    import sys

    from rig.sim.emulator import EmulatedPlc
    from tests.stack import free_port

    emu = EmulatedPlc(export_dir=tmp_path / "exports").start()
    port = free_port()
    secret = "s3cret-token-that-must-not-leak"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "serve", "--port", str(port), "--estop-port", str(free_port()), "--db", str(tmp_path / "rig.db"),
         "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"],
        env={**os.environ, "RIG_API_TOKEN": secret}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "rig serve did not come up"
            time.sleep(0.1)
        assert httpx.post(f"{url}/api/reset", headers={"Authorization": "Bearer not-the-token-x"}).status_code == 401
        r = httpx.post(f"{url}/api/token/rotate", json={}, headers={"Authorization": f"Bearer {secret}"})
        assert r.status_code == 200
        rotated = r.json()["token"]
        assert httpx.post(f"{url}/api/reset", headers={"Authorization": f"Bearer {rotated}"}).status_code == 200
    finally:
        proc.terminate()  # SIGTERM: a graceful stop
        out, _ = proc.communicate(timeout=30)
        emu.stop()
    # service.close() ran: exit code 0, and the store's last close checkpointed and removed the WAL
    assert proc.returncode == 0, out[-2000:]
    assert not (tmp_path / "rig.db-wal").exists()
    assert "rig service on http://" in out
    assert secret not in out and rotated not in out and "not-the-token-x" not in out


# ---------------------------------------------------------------- path roots


@pytest.fixture(scope="module")
def roots(stack, tmp_path_factory):
    """A valid sweep folder inside the root, and one outside it."""
    root = stack.tmp / "sweeps"
    root.mkdir(exist_ok=True)
    store = Store(stack.settings.service.database)
    try:
        export_sweep(store, 1, root / "good")
        outside = tmp_path_factory.mktemp("outside")
        export_sweep(store, 1, outside / "secret_sweep")
    finally:
        store.close()
    return root, outside / "secret_sweep"


def _import(stack, folder):
    return stack.post("/api/sweeps/import", {"folder": folder})


def test_import_inside_the_root_works(stack, roots):
    r = _import(stack, "good")
    assert r.status_code == 201, r.text
    assert stack.sweep(r.json()["id"])["state"] == "done"


@pytest.mark.parametrize("name", ["../outside", "../../etc", "good/../../x", "/etc", "/tmp", "//etc/passwd", "good/../.."])
def test_import_cannot_leave_the_root_by_name(stack, roots, name):
    r = _import(stack, name)
    assert r.status_code == 403 and "leaves the sweep folder root" in r.json()["detail"], r.text


def test_import_cannot_leave_the_root_by_absolute_path_to_a_real_sweep(stack, roots):
    _, outside = roots
    r = _import(stack, str(outside))
    assert r.status_code == 403 and "leaves the sweep folder root" in r.json()["detail"]


def test_import_cannot_leave_the_root_by_a_symlinked_folder(stack, roots):
    root, outside = roots
    link = root / "link_out"
    if not link.exists():
        link.symlink_to(outside, target_is_directory=True)
    r = _import(stack, "link_out")
    assert r.status_code == 403 and "leaves the sweep folder root" in r.json()["detail"]


def test_import_cannot_read_outside_the_root_through_a_symlinked_file(stack, roots):
    root, outside = roots
    folder = root / "trojan"
    if not folder.exists():
        shutil.copytree(root / "good", folder)
        victim = sorted(p for p in folder.iterdir() if p.name != "sweep.csv")[0]
        victim.unlink()
        victim.symlink_to(outside / victim.name)  # a valid export, but outside the root
    n = len(stack.service.store.list_sweeps())
    r = _import(stack, "trojan")
    assert r.status_code == 403 and "links out of the sweep folder root" in r.json()["detail"], r.text
    assert len(stack.service.store.list_sweeps()) == n


@pytest.mark.parametrize("name,code", [("bad\x00name", 422), ("a\nb", 422), ("does_not_exist", 404), ("", 422),
                                       ("x" * 501, 422)])
def test_import_of_a_bad_name_is_a_4xx_with_a_message(stack, roots, name, code):
    r = _import(stack, name)
    assert r.status_code == code and r.json()["detail"], r.text


# ---------------------------------------------------------------- body limits


def test_declared_oversized_body_is_refused_before_it_is_read(stack):
    limit = stack.settings.service.max_body_bytes
    r = stack.http.post("/api/sweeps", content=b"{" + b" " * limit + b"}", headers={**stack.auth, "Content-Type": "application/json"})
    assert r.status_code == 413 and f"exceeds {limit} bytes" in r.json()["detail"]


def test_chunked_oversized_body_is_refused(stack):
    limit = stack.settings.service.max_body_bytes
    sent = {"n": 0}

    def chunks():
        for _ in range(64):  # 64 x 16 kB = 1 MiB, far over the limit
            sent["n"] += 16384
            yield b" " * 16384

    try:
        r = stack.http.post("/api/sweeps", content=chunks(), headers={**stack.auth, "Content-Type": "application/json"})
        assert r.status_code == 413 and f"exceeds {limit} bytes" in r.json()["detail"]
    except httpx.HTTPError:
        pass  # the server may close the connection while the client still sends: refused all the same
    assert stack.rig.runner.active_id is None


def test_body_just_under_the_limit_is_read(stack):
    limit = stack.settings.service.max_body_bytes
    body = b'{"frequencies_hz": [50], "commands_pct": [60], "label": "' + b"x" * (limit - 200) + b'"}'
    assert len(body) < limit
    r = stack.http.post("/api/sweeps", content=body, headers={**stack.auth, "Content-Type": "application/json"})
    assert r.status_code == 422 and "label" in r.json()["detail"]  # read and validated: the label is too long


@pytest.mark.parametrize("value", ["abc", "-1", "1e9"])
def test_invalid_content_length_is_refused(stack, value):
    with httpx.Client(base_url=stack.url) as c:
        req = c.build_request("POST", "/api/reset", content=b"{}", headers={**stack.auth})
        req.headers["Content-Length"] = value
        try:
            r = c.send(req)
        except httpx.HTTPError:
            return  # h11 itself refused to send or parse it
        assert 400 <= r.status_code < 500
