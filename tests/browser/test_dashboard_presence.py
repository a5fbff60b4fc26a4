"""The dashboard as the operator's presence, in Chromium against the emulator at real time: a
sweep started from the page is attended and runs while the page is visible; hiding the tab ends
the page's presence, and the rig e-stops with that reason (outputs at 0 V on the PLC itself)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from rig.sim.testing import wait_until
from tests.stack import TOKEN, rig_stack

CHROMIUM = "/usr/bin/chromium"

pytestmark = [pytest.mark.skipif(not Path(CHROMIUM).exists() and shutil.which("chromium") is None,
                                 reason="Chromium is not installed (apt-get install chromium)"),
              pytest.mark.timeout(400)]

HIDE = """() => {
    Object.defineProperty(document, 'hidden', {configurable: true, get: () => true});
    Object.defineProperty(document, 'visibilityState', {configurable: true, get: () => 'hidden'});
    document.dispatchEvent(new Event('visibilitychange'));
}"""


def test_a_sweep_started_from_the_page_is_attended_and_stops_when_the_tab_is_hidden(tmp_path):
    from playwright.sync_api import sync_playwright

    with rig_stack(tmp_path, time_scale=1.0) as st, sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium"),
                               headless=True, args=["--no-sandbox", "--disable-gpu", "--no-first-run",
                                                    "--disable-background-networking", "--disable-sync"])
        try:
            page = b.new_context(viewport={"width": 1500, "height": 1300}).new_page()
            page.set_default_navigation_timeout(120_000)
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(st.url + "/")
            # without the token the page says it cannot be the operator
            page.wait_for_function("() => document.getElementById('presence-state').textContent.includes('no token')",
                                   timeout=60_000)
            page.fill("#token", TOKEN)
            page.click("#token-save")
            page.wait_for_function("() => document.getElementById('presence-state').className === 'good'", timeout=60_000)
            page.fill("#f-frequencies", "5, 10")
            page.fill("#f-commands", "40")
            page.fill("#f-periods", "12")
            page.click("#start")
            wait_until(lambda: st.http.get("/api/sweeps").json(), 30, 0.05, "the sweep started from the page")
            sid = st.http.get("/api/sweeps").json()[0]["id"]
            wait_until(lambda: st.emulator.status().state.name == "RUNNING", 30, 0.01, "the first run")
            page.wait_for_function("() => document.getElementById('presence-state').textContent.includes('attended sweep')",
                                   timeout=10_000)
            time.sleep(3.0)  # three bounds: the page's presence holds the run
            s = st.sweep(sid)
            assert s["state"] == "running" and s["request"]["unattended"] is False, s
            assert not st.emulator.status().estop_active
            presence = st.http.get("/api/health").json()["presence"]
            assert presence["armed_sweep"] == sid and presence["counted"] >= 8, presence
            page.evaluate(HIDE)
            hidden_at = time.monotonic()
            wait_until(lambda: st.emulator.status().estop_active, 10, 0.005, "the PLC's e-stop after the tab was hidden")
            assert time.monotonic() - hidden_at <= 1.5
            s = st.wait_state(sid, {"aborted"}, 30)
            assert "operator presence lost" in s["reason"] and "hidden" in s["reason"], s["reason"]
            st_ = st.emulator.status()
            assert st_.out1 == 0 and st_.out2 == 0
            assert "hidden" in page.text_content("#presence-state")
            assert not errors, errors
        finally:
            b.close()
