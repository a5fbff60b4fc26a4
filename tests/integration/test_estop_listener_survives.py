"""Issue 25.1: nothing a request does ends the e-stop listener (rig.sweep.estop_http). A failure
while serving one connection answers that one 500; a failure of the loop itself ends the
serving thread, which the supervisor restarts and health reports. Faults are injected into the
listener of the tests' stack; what reached the PLC is read from the emulated PLC."""

from __future__ import annotations

import httpx

from rig.sim.testing import wait_until
from tests.stack import TOKEN, rig_stack

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _url(st) -> str:
    return f"http://127.0.0.1:{st.endpoints.listener.port}/estop"


def test_an_exception_while_serving_one_request_answers_500_and_the_listener_serves_on(tmp_path):
    with rig_stack(tmp_path) as st:
        lst = st.endpoints.listener
        real, failed = lst._serve, []

        def serve_once_failing(conns, c, request):
            if not failed:
                failed.append(1)
                raise RuntimeError("injected failure")
            return real(conns, c, request)

        lst._serve = serve_once_failing
        r = httpx.post(_url(st), headers=AUTH, timeout=10)
        assert r.status_code == 500 and "listener failed on this request" in r.text
        r = httpx.post(_url(st), headers=AUTH, timeout=10)
        assert r.status_code == 200, r.text
        wait_until(lambda: st.emulator.status().estop_active, 10, 0.02, "the PLC's e-stop")
        assert lst.info()["restarts"] == 0


def test_a_failed_serving_thread_is_restarted_and_health_says_so(tmp_path):
    with rig_stack(tmp_path) as st:
        lst = st.endpoints.listener
        sel, failed = lst._sel, []
        real = sel.select

        def select_once_failing(timeout=None):
            if not failed:
                failed.append(1)
                raise RuntimeError("injected loop failure")
            return real(timeout)

        sel.select = select_once_failing  # type: ignore[method-assign]
        wait_until(lambda: lst.info()["restarts"] >= 1, 20, 0.02, "the supervisor's restart")

        def reported():
            h = st.http.get("/api/health").json()["estop_listener"]
            return h if h["restarts"] >= 1 else None

        h = wait_until(reported, 20, 0.1, "health to report the restart")
        assert "injected loop failure" in h["last_crash"] and h["error"] is None
        r = httpx.post(_url(st), headers=AUTH, timeout=10)
        assert r.status_code == 200, r.text
        wait_until(lambda: st.emulator.status().estop_active, 10, 0.02, "the PLC's e-stop")
