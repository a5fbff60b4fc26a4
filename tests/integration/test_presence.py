"""The operator's presence over the e-stop listener (rig.sweep.presence), end to end on the
emulated rig at real time: an attended sweep runs while its presence messages are counted and
e-stops (latched, outputs at 0 V on the PLC itself) when they stop or are not valid; an
unattended start needs a proven chain. What reached the PLC is read from the emulated PLC."""

from __future__ import annotations

import time

import httpx
import pytest

from rig.sim.testing import wait_until
from rig.store.commissioning import record_commissioning
from tests.presence import PresenceKeeper
from tests.stack import TOKEN, rig_stack

AUTH = {"Authorization": f"Bearer {TOKEN}"}
LONG = {"frequencies_hz": [5, 10, 15], "commands_pct": [40], "periods": 12, "unattended": False}


def _plc_latched(st) -> bool:
    s = st.emulator.status()
    return bool(s.estop_active) and s.out1 == 0 and s.out2 == 0


def _running(st, sid) -> bool:
    return st.sweep(sid)["state"] == "running" and st.emulator.status().state.name == "RUNNING"


@pytest.mark.serial
def test_an_attended_sweep_runs_while_present_and_estops_when_its_operator_goes(tmp_path):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        keeper = PresenceKeeper(st.listener_url, TOKEN).start()
        try:
            sid = st.post("/api/sweeps", LONG).json()["id"]
            wait_until(lambda: _running(st, sid), 30, 0.02, "the first run")
            time.sleep(2.5)  # 2.5 bounds: a keeper at 0.2 s holds it
            assert st.sweep(sid)["state"] == "running", st.sweep(sid)["reason"]
            assert not st.emulator.status().estop_active
            health = st.http.get("/api/health").json()["presence"]
            assert health["armed_sweep"] == sid and health["counted"] >= 5, health
        finally:
            keeper.stop()
        gone = keeper.last_ok
        assert gone is not None
        # the bound is 1.0 s and the monitor looks every 50 ms: latched within 1.5 s of the last counted message
        wait_until(lambda: _plc_latched(st), 5, 0.005, "the PLC's e-stop after the presence lapsed")
        latched_after = time.monotonic() - gone
        assert latched_after <= 1.5, f"the rig stopped {latched_after:.2f} s after the operator's last message"
        s = st.wait_state(sid, {"aborted"}, 30)
        assert "operator presence lost" in s["reason"], s["reason"]
        # latched: a new start is refused until a person's reset
        r = st.post("/api/sweeps", {**LONG, "unattended": True})
        assert r.status_code == 409, r.text
        assert st.post("/api/reset").status_code == 200
        wait_until(lambda: not st.emulator.status().estop_active, 20, 0.05, "the reset")


@pytest.mark.serial
def test_presence_messages_without_the_token_replayed_or_unchained_keep_nothing_running(tmp_path):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        url = f"{st.listener_url}/presence"
        first = httpx.post(url, headers=AUTH, timeout=5).json()  # a chain's start: counts for nothing
        assert first["counted"] is False and first["next"]
        ok = httpx.post(url, params={"nonce": first["next"]}, headers=AUTH, timeout=5)
        assert ok.status_code == 200 and ok.json()["counted"] is True
        again = httpx.post(url, params={"nonce": first["next"]}, headers=AUTH, timeout=5)
        assert again.status_code == 409 and again.json()["refused"] == "replayed", again.text
        unknown = httpx.post(url, params={"nonce": "A" * 22}, headers=AUTH, timeout=5)
        assert unknown.status_code == 409 and unknown.json()["refused"] == "unknown"
        assert httpx.post(url, params={"nonce": ok.json()["next"]}, timeout=5).status_code == 401
        assert httpx.post(url, params={"nonce": ok.json()["next"]}, timeout=5,
                          headers={"Authorization": "Bearer wrong-token-0123456789"}).status_code == 401

        sid = st.post("/api/sweeps", LONG).json()["id"]
        t0 = time.monotonic()
        # an attacker's loop: the same used nonce, fresh chains, no token; none of it counts
        stop = t0 + 4.0
        while time.monotonic() < stop and not _plc_latched(st):
            httpx.post(url, params={"nonce": first["next"]}, headers=AUTH, timeout=5)
            httpx.post(url, headers=AUTH, timeout=5)
            httpx.post(url, params={"nonce": "x"}, timeout=5)
            time.sleep(0.05)
        wait_until(lambda: _plc_latched(st), 5, 0.005, "the PLC's e-stop")
        assert time.monotonic() - t0 <= 1.5 + 0.5, "the start counts as presence once; nothing after it counted"
        s = st.wait_state(sid, {"aborted"}, 30)
        assert "operator presence lost" in s["reason"], s["reason"]
        refused = st.http.get("/api/health").json()["presence"]["refused"]
        assert refused["replayed"] >= 2, refused


def test_a_hidden_dashboard_ends_its_chain_and_the_reason_says_so(tmp_path):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        url = f"{st.listener_url}/presence"
        nonce = httpx.post(url, headers=AUTH, timeout=5).json()["next"]
        sid = st.post("/api/sweeps", LONG).json()["id"]
        r = httpx.post(url, params={"nonce": nonce, "leave": "hidden"}, headers=AUTH, timeout=5)
        assert r.status_code == 200 and r.json()["left"] == "hidden", r.text
        assert httpx.post(url, params={"nonce": nonce, "leave": "away"}, headers=AUTH, timeout=5).status_code == 400
        s = st.wait_state(sid, {"aborted"}, 30)
        assert "operator presence lost" in s["reason"] and "hidden" in s["reason"], s["reason"]
        wait_until(lambda: _plc_latched(st), 5, 0.01, "the PLC's e-stop")


def test_an_unattended_start_needs_the_chain_proven_at_the_last_commissioning(tmp_path):
    with rig_stack(tmp_path) as st:
        core = st.rig
        core.settings = core.settings.model_copy(
            update={"sweep": core.settings.sweep.model_copy(update={"emulated_chain": False})})
        body = {"frequencies_hz": [50], "commands_pct": [20], "periods": 6, "unattended": True}
        r = st.post("/api/sweeps", body)
        assert r.status_code == 409 and "no commissioning record" in r.json()["detail"], r.text
        report = {"plc": "emulator", "started": "2026-12-25T00:00:00+00:00", "passed": True,
                  "stages": [{"name": "connection", "passed": True}]}
        record_commissioning(core.store, report, "test")
        r = st.post("/api/sweeps", body)
        assert r.status_code == 409 and "no e-stop chain stage" in r.json()["detail"], r.text
        record_commissioning(core.store, {**report, "passed": False, "stages": [
            {"name": "chain", "passed": False, "reason": "the PLC did not see the chain open"}]}, "test")
        r = st.post("/api/sweeps", body)
        assert r.status_code == 409 and "did not pass" in r.json()["detail"], r.text
        record_commissioning(core.store, {**report, "stages": [{"name": "chain", "passed": True}]}, "test")
        r = st.post("/api/sweeps", body)
        assert r.status_code == 202, r.text
        s = st.wait_state(r.json()["id"], {"done"}, 120)
        assert s["request"]["unattended"] is True


def test_an_attended_start_is_refused_when_the_listener_cannot_hear_the_operator(tmp_path):
    with rig_stack(tmp_path) as st:
        st.endpoints.listener.error = "the e-stop port 127.0.0.1:1 is taken by another program"
        r = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6, "unattended": False})
        assert r.status_code == 409, r.text
        assert "presence" in r.json()["detail"] and "is taken" in r.json()["detail"]
        st.endpoints.listener.error = None
