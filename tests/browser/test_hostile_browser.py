"""The cross-origin attacks of issue 15 (items 8 and 9) in a real browser (Playwright + Debian's
chromium): a page of another origin tries the no-cors e-stop, a form post and framing the
dashboard; the dashboard and /docs run under their strict CSP without a violation, and /docs
loads nothing from outside the service.

Skips only where no Chromium is installed, as tests/browser/test_dashboard.py.
"""

from __future__ import annotations

import http.server
import shutil
import threading
import time
from pathlib import Path

import pytest

from tests.stack import free_port, rig_stack

CHROMIUM = "/usr/bin/chromium"

pytestmark = [
    pytest.mark.skipif(not Path(CHROMIUM).exists() and shutil.which("chromium") is None,
                       reason="Chromium is not installed (apt-get install chromium)"),
    pytest.mark.timeout(600),
]

# Records every CSP violation the page meets, from before its first script runs.
CSP_WATCH = """
window.__csp = [];
document.addEventListener('securitypolicyviolation',
    e => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI));
"""


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(
            executable_path=CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium"), headless=True,
            args=["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"])
        yield b
        b.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with rig_stack(tmp_path_factory.mktemp("hostile_browser")) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        yield st


@pytest.fixture()
def page(browser):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1100})
    ctx.add_init_script(CSP_WATCH)
    pg = ctx.new_page()
    # a bound, not a pace: on this shared 2-core machine chromium took up to 55 s to compile plotly.js
    pg.set_default_timeout(120_000)
    pg.set_default_navigation_timeout(120_000)
    errors, requests = [], []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("request", lambda r: requests.append(r.url))
    pg.errors, pg.requests = errors, requests
    yield pg
    ctx.close()


def estop_active(st) -> bool:
    st.emulator.wait_cycles(3)
    return bool(st.emulator.program.estop_active)


class EvilSite:
    """A page of another origin (another port on 127.0.0.1) that attacks the rig."""

    def __init__(self, rig_url: str):
        html = f"""<!doctype html><html><body>
<iframe id="framed" src="{rig_url}/" width="800" height="600"></iframe>
<form id="f" method="POST" action="{rig_url}/api/estop" target="sink"><input name="x" value="1"></form>
<iframe name="sink"></iframe>
<script>
window.results = [];
fetch("{rig_url}/api/estop", {{method: "POST", mode: "no-cors"}})
  .then(r => results.push("estop " + r.type), e => results.push("estop error " + e));
fetch("{rig_url}/api/reset", {{method: "POST", mode: "no-cors", body: "{{}}"}})
  .then(r => results.push("reset " + r.type), e => results.push("reset error " + e));
</script></body></html>""".encode()

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.send_header("Content-Length", str(len(html)))
                self.end_headers()
                self.wfile.write(html)

            def log_message(self, *a):
                pass

        self.port = free_port()
        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.port}/"

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def test_a_foreign_page_cannot_estop_post_or_frame_the_dashboard(stack, page):
    assert not estop_active(stack)
    evil = EvilSite(stack.url)
    try:
        page.goto(evil.url)
        page.wait_for_function("() => window.results && window.results.length === 2", timeout=120_000)
        page.evaluate("() => document.getElementById('f').submit()")  # a plain form post, the oldest CSRF
        time.sleep(1.0)
        assert not estop_active(stack), f"a page of another origin e-stopped the rig: {page.evaluate('window.results')}"
        # framing is refused by the browser: the frame never holds the dashboard
        framed = page.frame_locator("#framed")
        time.sleep(0.5)
        assert framed.locator("#estop").count() == 0, "the dashboard was framed by another site"
    finally:
        evil.close()
    assert stack.post("/api/reset").status_code == 200


def test_the_dashboard_runs_under_its_csp_and_its_estop_works(stack, page):
    page.goto(stack.url + "/")
    page.wait_for_function("() => document.getElementById('plc-mode').textContent === 'RUN'", timeout=120_000)
    page.click("#history-table tbody tr:first-child button")  # show the finished sweep
    page.wait_for_function(
        "() => (document.getElementById('plot-peak-frequency').data || []).some(t => t.y && t.y.length === 2)",
        timeout=120_000)
    page.wait_for_function("() => (document.getElementById('plot-bias').data || []).length >= 2", timeout=120_000)
    assert page.evaluate("window.__csp") == [], "the strict CSP blocked part of the dashboard"
    page.click("#estop")  # same origin: the guard lets it through, without a token
    page.wait_for_function("() => document.getElementById('message').textContent.startsWith('E-STOP')", timeout=10000)
    assert estop_active(stack)
    assert not page.errors, page.errors
    assert page.evaluate("window.__csp") == []
    assert stack.post("/api/reset").status_code == 200


def test_docs_render_offline_under_the_csp(stack, page):
    page.goto(stack.url + "/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=120_000)
    assert "EHES rig service" in page.text_content(".swagger-ui .info .title")
    page.wait_for_selector(".opblock-summary-path", timeout=10000)
    paths = {e.text_content().strip().replace("\u200b", "") for e in page.query_selector_all(".opblock-summary-path")}
    assert "/api/estop" in paths and "/api/sweeps" in paths
    outside = [u for u in page.requests if not u.startswith(stack.url + "/") and not u.startswith("data:")]
    assert not outside, f"/docs loaded from outside the service: {outside}"
    assert page.evaluate("window.__csp") == [], "the CSP blocked part of /docs"
    assert not page.errors, page.errors
