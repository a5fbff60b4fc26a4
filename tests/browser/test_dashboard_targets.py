"""A target-amplitude sweep from the dashboard's form, in Chromium (issue 29): each point shows
achieved against aimed, and a point that missed its target is marked."""

from __future__ import annotations

from tests.stack import rig_stack
from tests.browser.test_dashboard import _enter_token, browser, page, pytestmark  # noqa: F401 - fixtures and the skip

HIDDEN = {"valve2_gain_ratio": 0.8}


def test_targets_from_the_form_show_achieved_against_aimed_and_mark_a_miss(tmp_path, page):  # noqa: F811
    with rig_stack(tmp_path, effects=HIDDEN, seed=4) as st:
        page.watch.allow(422, "/api/sweeps")  # provoked below: an unreachable target
        page.goto(st.url + "/")
        _enter_token(page)
        page.fill("#f-frequencies", "50")
        page.fill("#f-targets", "0.9")  # beyond 100 % command at 50 Hz
        page.click("#start")
        page.wait_for_function("() => document.getElementById('message').textContent.includes('unreachable')",
                               timeout=30000)
        assert "'command'" in page.text_content("#message")
        assert st.http.get("/api/sweeps").json() == []
        page.fill("#f-frequencies", "20")
        page.fill("#f-targets", "0.3")
        page.fill("#f-periods", "6")
        page.click("#start")
        page.wait_for_function(
            "() => [...document.querySelectorAll('#points-table tbody tr')].some(r => r.lastChild.textContent.includes('reached'))",
            timeout=240000)
        rows = page.eval_on_selector_all("#points-table tbody tr", "rs => rs.map(r => [r.lastChild.textContent, r.lastChild.className])")
        # the hidden weak valve 2: the model's first command missed, the corrected second run landed
        assert len(rows) == 2, rows
        assert "run 1 of ≤3 · corrected" in rows[0][0] and "/ 0.300" in rows[0][0]
        assert "run 2 of ≤3 · reached" in rows[1][0] and rows[1][1] == "good"
        # a target that cannot converge in one run is marked as a miss
        page.fill("#f-targets", "0.25")
        sid = st.post("/api/sweeps", {"frequencies_hz": [20], "amplitudes_mm": [0.25], "target_max_runs": 1,
                                      "periods": 6}).json()["id"]
        page.evaluate(f"() => openSweep({sid})")
        page.wait_for_function(
            "() => [...document.querySelectorAll('#points-table tbody tr')].some(r => r.lastChild.className === 'bad')",
            timeout=240000)
        assert "missed" in page.text_content("#points-table tbody tr td:last-child")
        page.watch.stop()
