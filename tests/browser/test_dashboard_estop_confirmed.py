"""Issue 25.3: the dashboard's E-STOP counts only once the PLC confirms it (health's
``plc.estop_active``), never on a 200 alone. A local user's server on the e-stop port answered
``200 {"estop": true}`` and the page said "outputs at 0 V" while the PLC ran on. Here the rig
process's own listener is made to answer 200 without writing the PLC, which is what such a
server does; the page must then fall back to /api/estop, and the PLC must be e-stopped."""

from __future__ import annotations

from rig.sim.testing import wait_until
from rig.protocol import wire
from tests.browser.test_dashboard import _enter_token, browser, page, pytestmark, served  # noqa: F401 - fixtures


def test_a_200_that_did_not_estop_the_plc_is_not_taken_for_an_estop(tmp_path, page):  # noqa: F811
    with served(tmp_path, page) as st:
        lst = st.endpoints.listener
        answered = []

        def fake_act():  # a 200 {"estop": true} and nothing written to the PLC
            answered.append(1)
            return wire.EstopResult(estop=True, aborted_sweep=None)

        lst._act = fake_act
        page.goto(st.url + "/")
        _enter_token(page)
        page.wait_for_function("() => document.getElementById('plc-mode').textContent === 'RUN'", timeout=15000)
        page.wait_for_function("() => state.estopPort > 0", timeout=15000)
        via_api = []
        page.on("request", lambda r: via_api.append(r.url) if r.url.endswith("/api/estop") else None)
        page.click("#estop")
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('E-STOP latched')", timeout=20000)
        assert answered, "the page did not try the listener"
        assert via_api, "the page took the listener's 200 for an e-stop and did not send /api/estop too"
        assert page.text_content("#message").startswith("E-STOP latched: outputs at 0 V (the PLC's own state)")
        wait_until(lambda: st.emulator.status().estop_active, 10, 0.02, "the PLC's e-stop")
