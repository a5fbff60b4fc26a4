"""The dashboard after an e-stop (issue 24), in Chromium (Playwright + Debian's chromium) against
the emulator: a red "E-STOP ACTIVE — press Reset to clear" banner until a person's Reset; while
it shows, Start is disabled and Mode is not green, and the e-stop's confirmation is not green.
A fault a person must look at gets the same banner, naming the fault."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from rig.plc.interface import Fault
from tests.stack import TOKEN, rig_stack

CHROMIUM = "/usr/bin/chromium"

pytestmark = [pytest.mark.skipif(not Path(CHROMIUM).exists() and shutil.which("chromium") is None,
                                 reason="Chromium is not installed (apt-get install chromium)"),
              pytest.mark.timeout(400)]

BANNER_VISIBLE = "() => !document.getElementById('estop-banner').hidden"
BANNER_HIDDEN = "() => document.getElementById('estop-banner').hidden"


@pytest.fixture()
def page():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium"),
                               headless=True, args=["--no-sandbox", "--disable-gpu", "--no-first-run",
                                                    "--disable-background-networking", "--disable-sync"])
        pg = b.new_context(viewport={"width": 1500, "height": 1300}).new_page()
        pg.set_default_navigation_timeout(120_000)  # 3.5 MB of plotly.js on a loaded machine
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        yield pg
        b.close()
        assert not errors, f"JavaScript errors on the page: {errors}"


def _look(page) -> dict:
    return page.evaluate("""() => ({
        banner: document.getElementById('estop-banner').textContent,
        bannerHidden: document.getElementById('estop-banner').hidden,
        bannerColour: getComputedStyle(document.getElementById('estop-banner')).backgroundColor,
        startDisabled: document.getElementById('start').disabled,
        mode: document.getElementById('plc-mode').textContent,
        modeClass: document.getElementById('plc-mode').className,
        modeColour: getComputedStyle(document.getElementById('plc-mode')).color,
        message: document.getElementById('message').textContent,
        messageClass: document.getElementById('message').className,
        messageColour: getComputedStyle(document.getElementById('message')).backgroundColor,
    })""")


GREEN_TEXT = "rgb(21, 128, 61)"  # .good
GREEN_MESSAGE = "rgb(220, 252, 231)"  # #message.ok


def test_the_e_stop_banner_holds_until_reset_and_start_is_disabled_meanwhile(tmp_path, page):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        page.goto(st.url + "/")
        page.fill("#token", TOKEN)
        page.click("#token-save")
        page.wait_for_function("() => document.getElementById('plc-mode').className === 'good'", timeout=60_000)
        before = _look(page)
        assert before["bannerHidden"] and not before["startDisabled"] and before["mode"] == "RUN", before
        # the heartbeat says whether it beats, not a bare counter
        assert page.text_content("#plc-heartbeat").startswith("OK") and page.get_attribute("#plc-heartbeat", "class") == "good"
        sid = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [100], "periods": 8}).json()["id"]
        deadline = time.monotonic() + 30
        while st.emulator.outputs == (0, 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert st.emulator.outputs != (0, 0), "the run plays"
        page.click("#estop")
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('E-STOP latched: outputs at 0 V')",
                               timeout=10_000)
        page.wait_for_function(BANNER_VISIBLE, timeout=10_000)
        page.wait_for_function("() => document.getElementById('start').disabled", timeout=10_000)
        during = _look(page)
        assert during["banner"] == "E-STOP ACTIVE — press Reset to clear", during
        assert during["bannerColour"] == "rgb(220, 38, 38)", during  # red
        assert during["startDisabled"]
        assert during["mode"] == "RUN" and during["modeClass"] != "good" and during["modeColour"] != GREEN_TEXT, during
        assert during["messageClass"] != "ok" and during["messageColour"] != GREEN_MESSAGE, during
        assert st.sweep(sid)["state"] in ("aborted", "running")  # the e-stop ends it
        # the banner stays: several health polls later it is still there
        time.sleep(4.5)
        assert not _look(page)["bannerHidden"] and _look(page)["startDisabled"]
        # the API refuses a start meanwhile, whatever the page does
        assert st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6}).status_code == 409
        page.click("#reset")
        page.wait_for_function(BANNER_HIDDEN, timeout=15_000)
        page.wait_for_function("() => !document.getElementById('start').disabled", timeout=15_000)
        after = _look(page)
        assert after["modeClass"] == "good" and after["message"] == "PLC reset", after


def test_a_fault_a_person_must_look_at_gets_the_banner_with_its_name(tmp_path, page):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        page.goto(st.url + "/")
        page.fill("#token", TOKEN)
        page.click("#token-save")
        page.wait_for_function("() => document.getElementById('plc-mode').className === 'good'", timeout=60_000)
        st.emulator.latch_fault(Fault.END_STOP)
        page.wait_for_function(BANNER_VISIBLE, timeout=15_000)
        look = _look(page)
        assert look["banner"] == "PLC FAULT (end_stop) — press Reset to clear" and look["startDisabled"], look
        assert "only a person's reset clears it" in page.get_attribute("#estop-banner", "title")
        page.click("#reset")
        page.wait_for_function(BANNER_HIDDEN, timeout=15_000)
        assert not _look(page)["startDisabled"]
