"""The dashboard's model panel in a real browser (issue 12): adopt a diagnosis from the page, see the
adopted version's traces beside the measurement, confirm it on a fresh sweep and read the table.
Every number the page draws is checked against the API. Skips only where no Chromium is installed."""

import httpx
import pytest

from tests.browser.test_dashboard import ARTIFACTS, _enter_token, _traces, browser, page, pytestmark, served  # noqa: F401


def test_adopt_a_diagnosis_from_the_page_and_confirm_it(tmp_path, page):  # noqa: F811
    with served(tmp_path, page, effects={"valve2_gain_ratio": 0.8}) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [5, 20, 50], "commands_pct": [20, 100], "periods": 8}).json()["id"]
        assert st.wait_state(sid, {"done"}, timeout=180)["state"] == "done"
        r = httpx.post(f"{st.url}/api/sweeps/{sid}/diagnose", headers=st.auth, timeout=900)
        assert r.status_code == 200 and r.json()["cause"] == "valve_mismatch", r.text
        page.goto(st.url + "/")
        _enter_token(page)
        page.wait_for_function(f"() => document.getElementById('sweep-id').textContent === '{sid}'", timeout=20000)
        assert page.text_content("#model-active").startswith("v0: baseline")
        page.wait_for_selector("#adopt-diagnosis", timeout=20000)
        page.click("#adopt-diagnosis")
        page.wait_for_function("() => document.getElementById('message').textContent.includes('adopted')", timeout=20000)
        models = st.http.get("/api/models").json()
        vid = models["active"]
        assert vid == 1 and models["versions"][1]["provenance"]["sweep_id"] == sid
        page.wait_for_function("() => document.getElementById('model-active').textContent.startsWith('v1:')", timeout=20000)
        # The point plots now show the adopted version beside the measurement and the baseline the sweep ran.
        name = f"active v{vid} bias gain"
        page.wait_for_function(f"() => (document.getElementById('plot-bias').data || []).some(t => t.name === '{name}')",
                               timeout=60000)
        sel = int(page.eval_on_selector("#points-table tr.selected", "e => e.dataset.index"))
        again = st.http.get(f"/api/sweeps/{sid}/points/{sel}?model={vid}").json()["model"]
        bias = {t["name"]: t for t in _traces(page, "plot-bias")}
        assert bias[name]["y"] == pytest.approx(again["curves"]["bias_gain"], abs=1e-12)
        point = st.http.get(f"/api/sweeps/{sid}/points/{sel}").json()
        assert bias["simulated bias gain"]["y"] == pytest.approx(point["simulated"]["bias_gain"], abs=1e-12)
        # Across the sweep: the adopted version's peak bias gain per point, as the API re-simulates it.
        page.wait_for_function(f"() => (document.getElementById('plot-peak-frequency').data || [])"
                               f".filter(t => t.name.startsWith('active v{vid}') && t.y.length === 3).length === 2", timeout=90000)
        peak = {t["name"]: t for t in _traces(page, "plot-peak-frequency")}
        for p in st.sweep(sid)["points"]:
            if p["command_pct"] == 100:
                i = peak[f"active v{vid} 100 %"]["x"].index(p["frequency_hz"])
                want = st.http.get(f"/api/sweeps/{sid}/points/{p['index']}?model={vid}").json()["model"]["summary"]["peak_bias_gain"]
                assert peak[f"active v{vid} 100 %"]["y"][i] == pytest.approx(want, abs=1e-12)
        # The other two sweep plots carry the version too: improvement per frequency, peak per command.
        page.wait_for_function(f"() => (document.getElementById('plot-improvement').data || [])"
                               f".some(t => t.name === 'active v{vid} 100 %')", timeout=60000)
        gain = {t["name"]: t for t in _traces(page, "plot-improvement")}
        by_c = {t["name"]: t for t in _traces(page, "plot-peak-command")}
        for p in st.sweep(sid)["points"]:
            want = st.http.get(f"/api/sweeps/{sid}/points/{p['index']}?model={vid}").json()["model"]["summary"]
            if p["command_pct"] == 100:
                i = gain[f"active v{vid} 100 %"]["x"].index(p["frequency_hz"])
                assert gain[f"active v{vid} 100 %"]["y"][i] == pytest.approx(want["improvement"], abs=1e-12)
            f_name = f"active v{vid} {p['frequency_hz']:g} Hz"
            i = by_c[f_name]["x"].index(p["command_pct"])
            assert by_c[f_name]["y"][i] == pytest.approx(want["peak_bias_gain"], abs=1e-12)
        # Confirm it on a fresh sweep from the page; the before/after table is the API's confirmation.
        page.click(f"#models-table tr[data-id='{vid}'] .model-confirm")
        page.wait_for_function("() => /confirms model version 1/.test(document.getElementById('message').textContent)", timeout=20000)
        page.wait_for_function(f"() => document.getElementById('sweep-id').textContent !== '{sid}'", timeout=20000)
        sid2 = int(page.text_content("#sweep-id"))
        assert f"sweep {sid2} started: it confirms model version {vid}" in page.text_content("#message")
        page.wait_for_function("() => document.getElementById('sweep-state').textContent === 'done'", timeout=180000)
        page.wait_for_selector("#confirmation-table", timeout=60000)
        c = st.sweep(sid2)["confirmation"]
        assert c["state"] == "done" and c["model_id"] == vid
        row = page.eval_on_selector("#confirmation-table tr[data-metric='peak_bias_gain_max']",
                                    "e => Array.from(e.children).map(td => td.textContent)")
        assert float(row[1]) == pytest.approx(c["baseline_error"]["peak_bias_gain_max"], abs=1e-4)
        assert float(row[2]) == pytest.approx(c["model_error"]["peak_bias_gain_max"], abs=1e-4)
        assert c["model_error"]["peak_bias_gain_max"] < c["baseline_error"]["peak_bias_gain_max"] / 5
        # The confirmation sweep ran the adopted version live; the baseline is drawn beside it.
        page.wait_for_function("() => (document.getElementById('plot-bias').data || []).some(t => t.name === 'baseline bias gain')",
                               timeout=60000)
        sel2 = int(page.eval_on_selector("#points-table tr.selected", "e => e.dataset.index"))
        base = st.http.get(f"/api/sweeps/{sid2}/points/{sel2}?model=0").json()["model"]
        bias = {t["name"]: t for t in _traces(page, "plot-bias")}
        assert bias["baseline bias gain"]["y"] == pytest.approx(base["curves"]["bias_gain"], abs=1e-12)
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard_model_confirmation.png"), full_page=True)
