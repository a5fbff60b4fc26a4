"""The operator dashboard in a real browser (Playwright + Debian's chromium) against the emulator.

Skips only where no Chromium is installed; CI installs it (.ci/run). Every test fails on a
console error, a failed request or an HTTP error response it did not provoke on purpose.
"""

import shutil
import time
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from rig.plc import interface as I

from tests.stack import TOKEN, rig_stack

CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(__file__).parents[1] / "artifacts"

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists() and shutil.which("chromium") is None,
                                reason="Chromium is not installed (apt-get install chromium)")


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(
            executable_path=CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium"),
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"],
        )
        yield b
        b.close()


class PageWatch:
    """Everything that went wrong in the browser: console errors, failed requests, HTTP errors.

    A test declares the error responses it provokes on purpose with ``allow(status, path)``;
    the browser's console line for such a response ("Failed to load resource: ... 422") is
    then allowed too. Anything else fails the test.
    """

    def __init__(self):
        self.problems: list[str] = []
        self.allowed: set[tuple[int, str]] = set()
        self.responses: list[tuple[int, str]] = []
        self.stopped = False

    def allow(self, status: int, path: str) -> None:
        self.allowed.add((status, path))

    def _path(self, url: str) -> str:
        return urlsplit(url).path

    def on_console(self, msg) -> None:
        if self.stopped or msg.type != "error":
            return
        url = (msg.location or {}).get("url", "")
        if msg.text.startswith("Failed to load resource") and any(
                self._path(url) == p and str(s) in msg.text for s, p in self.allowed):
            return
        self.problems.append(f"console error: {msg.text} ({url})")

    def on_request_failed(self, req) -> None:
        if not self.stopped:
            self.problems.append(f"request failed: {req.method} {req.url}: {req.failure}")

    def on_response(self, resp) -> None:
        if self.stopped:
            return
        self.responses.append((resp.status, self._path(resp.url)))
        if resp.status >= 400 and (resp.status, self._path(resp.url)) not in self.allowed:
            self.problems.append(f"HTTP {resp.status}: {resp.request.method} {resp.url}")

    def stop(self) -> None:
        """Stop watching (before the test's server goes away and the page's live stream breaks)."""
        self.stopped = True


@pytest.fixture()
def page(browser):
    ctx = browser.new_context(viewport={"width": 1500, "height": 1300})
    pg = ctx.new_page()
    # Loading the page (3.5 MB of plotly.js) took 27-40 s with the machine's load average at 22:
    # wait for it with a bound that holds on a busy machine, not Playwright's 30 s default.
    pg.set_default_navigation_timeout(120_000)
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    external = []
    pg.on("request", lambda r: external.append(r.url) if not r.url.startswith(("http://127.0.0.1", "data:")) else None)
    watch = PageWatch()
    pg.on("console", watch.on_console)
    pg.on("requestfailed", watch.on_request_failed)
    pg.on("response", watch.on_response)
    pg.watch = watch
    yield pg
    watch.stop()
    ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"
    assert not external, f"the page loaded something from outside the rig network: {external}"
    assert not watch.problems, "the browser met errors:\n  " + "\n  ".join(watch.problems)


@contextmanager
def served(tmp_path, page, **kw):
    """rig_stack, and the page's error watch stopped before the stack shuts down (its SSE stream then breaks)."""
    with rig_stack(tmp_path, **kw) as st:
        yield st
        page.watch.stop()


def _enter_token(page):
    page.fill("#token", TOKEN)
    page.click("#token-save")
    assert "kept" in page.text_content("#token-state")


def _traces(page, plot_id):
    return page.evaluate(f"() => (document.getElementById('{plot_id}').data || []).map(t => ({{name: t.name, x: Array.from(t.x || []), y: Array.from(t.y || []), "
                         f"line: t.line || {{}}, opacity: t.opacity === undefined ? 1 : t.opacity, showlegend: t.showlegend !== false}}))")


def test_a_plc_that_stops_running_the_rig_program_is_named_on_the_dashboard(tmp_path, page):
    """Issue 19: the client writes nothing to it, and the reason is on the dashboard, not only in health."""
    with served(tmp_path, page) as st:
        page.goto(st.url + "/")
        page.wait_for_function("() => document.getElementById('plc-mode').textContent === 'RUN'", timeout=15000)
        st.emulator.signature_override = (I.PROGRAM_VERSION + 1, I.PROGRAM_MAGIC)  # someone loaded another version
        page.wait_for_function(
            "() => /not the rig's program, nothing written: .*version %d/.test(document.getElementById('plc-mode').textContent)"
            % (I.PROGRAM_VERSION + 1), timeout=15000)
        assert "bad" in page.get_attribute("#plc-mode", "class")
        st.emulator.signature_override = None  # the rig's program is back: identified again, reading only until then
        page.wait_for_function("() => document.getElementById('plc-mode').textContent === 'RUN'", timeout=20000)


def test_live_sweep_shows_measured_and_simulated_in_the_plots(tmp_path, page):
    # real time and 20 periods a run: the 4 points take ~10 s, long enough to see the sweep running
    # with points done (at 0.1 and 6 periods it could end between two polls: a CI run failed so)
    with served(tmp_path, page, time_scale=1.0) as st:
        page.goto(st.url + "/")
        assert page.title() == "EHES rig"
        page.wait_for_function("() => document.getElementById('plc-mode').textContent === 'RUN'", timeout=15000)
        assert "127.0.0.1" in page.text_content("#plc-address")
        _enter_token(page)
        page.fill("#f-frequencies", "50, 40")
        page.fill("#f-commands", "60, 100")
        page.fill("#f-periods", "20")
        page.fill("#f-label", "browser test")
        page.click("#start")
        page.wait_for_function("() => /sweep \\d+ started/.test(document.getElementById('message').textContent)", timeout=10000)
        # Points appear live: first one, while the sweep is still running.
        page.wait_for_function(
            "() => (document.getElementById('plot-peak-frequency').data || []).some(t => t.y && t.y.length >= 1)", timeout=60000)
        # issue 24: the History row follows the sweep card while the sweep runs (it lagged: 4/50 beside 24/50)
        page.wait_for_function("""() => {
            const card = document.getElementById('sweep-count').textContent.replace(/\\s/g, '').split('(')[0];
            const row = document.querySelector(`#history-table tr[data-sweep-id="${document.getElementById('sweep-id').textContent}"]`);
            return row && document.getElementById('sweep-state').textContent === 'running'
                && !card.startsWith('0/') && row.children[3].textContent === card;
        }""", timeout=20000)
        page.wait_for_function("() => document.getElementById('sweep-state').textContent === 'done'", timeout=90000)
        # the green "sweep N started" goes once that sweep has ended
        page.wait_for_function("() => document.getElementById('message').hidden", timeout=10000)
        page.wait_for_function(
            "() => (document.getElementById('plot-peak-frequency').data || []).filter(t => t.y && t.y.length === 2).length === 4",
            timeout=10000)
        sid = int(page.text_content("#sweep-id"))
        api = st.sweep(sid)
        assert api["state"] == "done" and len(api["points"]) == 4
        by = {(p["frequency_hz"], p["command_pct"]): p for p in api["points"]}
        traces = {t["name"]: t for t in _traces(page, "plot-peak-frequency")}
        assert set(traces) == {"measured 60 %", "simulated 60 %", "measured 100 %", "simulated 100 %"}
        for c in (60, 100):
            for kind in ("measured", "simulated"):
                t = traces[f"{kind} {c} %"]
                assert t["x"] == [40, 50]
                assert t["y"] == pytest.approx([by[(f, c)][kind]["peak_bias_gain"] for f in (40, 50)], abs=1e-12)
        vs_command = {t["name"]: t for t in _traces(page, "plot-peak-command")}
        assert vs_command["measured 50 Hz"]["x"] == [60, 100]
        bias = {t["name"]: t for t in _traces(page, "plot-bias")}
        sel = int(page.eval_on_selector("#points-table tr.selected", "e => e.dataset.index"))
        point = st.http.get(f"/api/sweeps/{sid}/points/{sel}").json()  # the curves: the point's own resource
        assert len(bias["measured bias gain"]["y"]) == 400
        assert bias["simulated bias gain"]["y"] == pytest.approx(point["simulated"]["bias_gain"], abs=1e-12)
        assert {t["name"] for t in _traces(page, "plot-gains")} >= {"measured gain_s", "measured gain_d", "simulated gain_d"}
        # issue 24: one legend entry per group; measured wide and translucent under the dashed simulated line
        shown = [t["name"] for t in _traces(page, "plot-peak-command") if t.get("showlegend", True)]
        assert shown == ["measured 40 Hz", "measured 50 Hz"], shown
        m, q = vs_command["measured 50 Hz"], vs_command["simulated 50 Hz"]
        assert m["line"]["width"] > 2 * q["line"]["width"] and m["opacity"] < 1 and q["line"]["dash"] == "dash"
        assert bias["measured bias gain"]["line"]["width"] > bias["simulated bias gain"]["line"]["width"]
        # the heartbeat is a word (its age), not a bare counter; the PLC's "done" between runs says so
        assert page.text_content("#plc-heartbeat") == "OK"
        assert page.evaluate("""() => { const saved = state.sweep;
            state.sweep = { id: 7, progress: { current: { index: 3 } } };
            const t = plcStateText({ state: "done", fault: "none" }, 7); state.sweep = saved; return t; }""") \
            == "between runs of point #3 (PLC done)"
        assert page.evaluate("() => plcStateText({ state: 'fault', fault: 'estop' }, null)") == "fault (estop)"
        assert len(page.query_selector_all("#points-table tbody tr")) == 4
        page.wait_for_function("() => document.querySelector('#history-table tbody').textContent.includes('browser test')")
        assert page.text_content("#export-last").endswith(".txt")
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard_finished_sweep.png"), full_page=True)


def test_bad_form_value_shows_the_api_message(tmp_path, page):
    with served(tmp_path, page) as st:
        page.watch.allow(422, "/api/sweeps")  # provoked: the API refuses the bad values
        page.goto(st.url + "/")
        _enter_token(page)
        page.fill("#f-frequencies", "7.3")
        page.click("#start")
        page.wait_for_function("() => document.getElementById('message').textContent.includes('422')", timeout=10000)
        assert "nearest that work: 7.2 Hz or 7.5 Hz" in page.text_content("#message")
        page.fill("#f-frequencies", "20")
        page.fill("#f-commands", "150")
        page.click("#start")
        page.wait_for_function("() => document.getElementById('message').textContent.includes('outside 0–100')", timeout=10000)
        assert st.http.get("/api/sweeps").json() == []  # nothing was started


def test_start_without_token_shows_401(tmp_path, page):
    with served(tmp_path, page) as st:
        page.watch.allow(401, "/api/sweeps")  # provoked: no token
        page.goto(st.url + "/")
        page.click("#start")
        page.wait_for_function("() => document.getElementById('message').textContent.includes('401')", timeout=10000)
        assert st.http.get("/api/sweeps").json() == []


def test_estop_works_without_token_and_shows_in_page_and_api(tmp_path, page):
    with served(tmp_path, page, time_scale=1.0) as st:
        page.goto(st.url + "/")  # no token entered in this page
        # the sweep starts once the page is there: loading it on a busy machine can outlast the 3.2 s point
        sid = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [100], "periods": 8}).json()["id"]
        deadline = time.monotonic() + 20
        while st.emulator.outputs == (0, 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert st.emulator.outputs != (0, 0)
        assert page.is_visible("#estop")
        page.click("#estop")
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('E-STOP latched: outputs at 0 V')", timeout=5000)
        st.emulator.wait_cycles(2)  # zero within 2 PLC cycles of the write
        assert st.emulator.outputs == (0, 0)
        page.wait_for_function("() => document.getElementById('sweep-state').textContent === 'aborted'", timeout=10000)
        assert st.sweep(sid)["state"] == "aborted" and st.sweep(sid)["reason"] == "e-stop"
        assert st.http.get("/api/health").json()["plc"]["estop_active"]


def test_an_open_estop_chain_and_the_valve_enable_show_on_the_dashboard(tmp_path, page):
    with served(tmp_path, page) as st:
        page.goto(st.url + "/")
        page.wait_for_function("() => document.getElementById('plc-chain').textContent === 'closed · valve enable off'",
                               timeout=15000)
        st.emulator.estop_chain_open = True  # an e-stop button pressed on the rig
        page.wait_for_function("() => document.getElementById('plc-chain').textContent.startsWith('OPEN')", timeout=15000)
        assert page.get_attribute("#plc-chain", "class") == "bad"
        plc = st.http.get("/api/health").json()["plc"]
        assert plc["estop_chain_open"] is True and plc["valve_enable"] is False and plc["fault"] == "estop_chain"


def test_estop_with_a_token_goes_to_the_rig_process_listener_and_the_api_at_once(tmp_path, page):
    """With the token kept, the button e-stops through the rig process's own listener (CORS and
    CSP let the page reach it) and through the API's /api/estop at once: a flood of one path
    delays nothing on the other."""
    with served(tmp_path, page) as st:
        page.goto(st.url + "/")
        _enter_token(page)
        page.wait_for_function("() => document.getElementById('plc-mode').textContent === 'RUN'", timeout=15000)
        page.wait_for_function("() => state.estopPort > 0", timeout=15000)  # health told the page its port
        via_api = []
        page.on("request", lambda r: via_api.append(r.url) if r.url.endswith("/api/estop") else None)
        assert st.endpoints.listener.served == 0
        page.click("#estop")
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('E-STOP latched: outputs at 0 V')", timeout=5000)
        assert st.endpoints.listener.served == 1
        assert via_api
        assert st.emulator.status().estop_active


def test_diagnosis_shows_cause_parameter_and_gain(tmp_path, page):
    with served(tmp_path, page, effects={"valve2_gain_ratio": 0.8}) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [5, 20, 50], "commands_pct": [20, 100], "periods": 8}).json()["id"]
        assert st.wait_state(sid, {"done"}, timeout=180)["state"] == "done"
        page.goto(st.url + "/")
        _enter_token(page)
        page.wait_for_function(f"() => document.getElementById('sweep-id').textContent === '{sid}'", timeout=10000)
        page.click("#diagnose")
        page.wait_for_selector("#diagnosis-cause", timeout=600000)  # the diagnosis runs in the request
        assert page.text_content("#diagnosis-cause") == "valve_mismatch"
        assert page.text_content("#diagnosis-verdict") == "explained"
        body = page.text_content("#diagnosis-body")
        assert "valve2_gain_ratio = 0.8" in body and "95 %" in body and "less error" in body
        assert "valve_mismatch: parameter" in page.text_content("#diagnosis-causes")
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard_diagnosis.png"), full_page=True)


def test_diagnosis_panel_shows_outliers_what_is_left_and_runs_the_proposed_points(tmp_path, page):
    """The panel draws what the JSON says; its button starts a sweep with the proposed points."""
    with rig_stack(tmp_path) as st:
        page.goto(st.url + "/")
        _enter_token(page)
        d = {"verdict": "partly_explained", "cause": "sensor_gain",
             "causes": [{"cause": "sensor_gain", "parameters": {"sensor_gain": 1.03}, "interval": {"sensor_gain": [1.02, 1.04]}}],
             "ambiguous": [{"causes": [{"cause": "supply_pressure", "parameters": {"supply_pressure": 6.3e6},
                                        "interval": {"supply_pressure": [6.2e6, 6.4e6]}}], "why": "fits as well"}],
             "outliers": [{"file": "0006_f20_c30_dual.txt", "frequency_hz": 20, "command_pct": 30, "valves": "dual", "why": "reads -6 %"}],
             "next_experiment": [{"frequency_hz": 2, "command_pct": 100, "valves": "dual", "why": "differ"},
                                 {"frequency_hz": 3, "command_pct": 100, "valves": "single", "why": "differ"}],
             "unexplained": {"text": "4 of 16 runs are still beyond the chain's accuracy"},
             "gain": {"error_reduction_pct": 55.0}, "summary": "summary text"}
        page.evaluate("d => renderDiagnosis(d)", d)
        assert page.text_content("#diagnosis-verdict") == "partly_explained"
        assert "0006_f20_c30_dual.txt" in page.text_content("#diagnosis-outliers")
        assert "4 of 16 runs" in page.text_content("#diagnosis-unexplained")
        assert "2 Hz, 100 %, dual" in page.text_content("#diagnosis-next")
        assert "supply_pressure" in page.text_content("#diagnosis-body")
        before = {s["id"] for s in st.http.get("/api/sweeps").json()}
        page.click("#run-next")
        page.wait_for_function("() => document.getElementById('message').textContent.includes('proposed points')", timeout=10000)
        new = [s for s in st.http.get("/api/sweeps").json() if s["id"] not in before]
        assert len(new) == 1
        req = st.sweep(new[0]["id"])
        assert sorted(p["frequency_hz"] for p in req["points"]) == [2, 3] and {p["command_pct"] for p in req["points"]} == {100}
        st.http.post("/api/estop")
