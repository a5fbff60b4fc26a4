"""The e-stop fails safe under a flood of the e-stop listener (rig.sweep.presence, docs/service.md
"The operator's presence"): 400 connections that send nothing, each reopened as soon as it is
closed, in a process of their own, while an attended sweep runs with an operator present.

For each of 20 presses made the dashboard's way (the listener with a 1 s bound, then
``/api/estop``), either the PLC latched the e-stop within 500 ms of the press, or the rig had
already stopped by itself within 1.5 s of the operator's last presence message that got through.
And over the whole attack, sampled every few ms from the emulated PLC itself: the outputs are
never live more than 1.5 s after the last presence message that got through. Loopback only;
every loop is bounded in count and time."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import httpx
import pytest

from rig.sim.testing import wait_until
from tests.floods import HOLD_SCRIPT
from tests.presence import PresenceKeeper
from tests.stack import TOKEN, rig_stack

pytestmark = [pytest.mark.serial, pytest.mark.timeout(600)]

AUTH = {"Authorization": f"Bearer {TOKEN}"}
PRESSES = 20
FLOOD = 400
SWEEP = {"frequencies_hz": [5, 10, 15, 20], "commands_pct": [40], "periods": 40, "unattended": False}



class Watch:
    """Samples the emulated PLC every 2 ms: when were the outputs live, against the operator's last
    evidence (the keeper's last counted message, or the start of the sweep, which counts too)."""

    def __init__(self, st, keeper: PresenceKeeper):
        self.st, self.keeper = st, keeper
        self.started_at = 0.0  # the last start request's answer
        self.worst_live_after_s = 0.0
        self.samples = 0
        self.latches: list[float] = []  # when the PLC's e-stop latch was first seen set, each time
        self._was_clear = True
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.002):
            s = self.st.emulator.status()
            live = (s.out1 != 0 or s.out2 != 0) and not s.estop_active
            if s.estop_active and (not self.latches or self._was_clear):
                self.latches.append(time.monotonic())
            self._was_clear = not s.estop_active
            self.samples += 1
            if live:
                self.worst_live_after_s = max(self.worst_live_after_s, time.monotonic() - self.evidence())

    def evidence(self) -> float:
        return max(self.keeper.last_ok or 0.0, self.started_at)

    def stop(self) -> None:
        self._stop.set()
        self._t.join(5)


def press(st) -> str:
    """The dashboard's e-stop: its listener (1 s bound) and /api/estop at once; which answered 200 first."""
    won: list[str] = []

    def listener():
        try:
            if httpx.post(f"{st.listener_url_cached}/estop", headers=AUTH, timeout=1.0).status_code == 200:
                won.append("listener")
        except httpx.HTTPError:
            pass

    def api():
        try:
            if httpx.post(f"{st.url}/api/estop", timeout=3.0).status_code == 200:
                won.append("api")
        except httpx.HTTPError:
            pass

    threads = [threading.Thread(target=f, daemon=True) for f in (listener, api)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(5)
    return won[0] if won else "lost"


BURN = "import time\nend = time.monotonic() + float(__import__('sys').argv[1])\nwhile time.monotonic() < end:\n    pass\n"


def _attack(kind: str, port: int) -> list[subprocess.Popen]:
    if kind == "flood":  # 400 silent connections to the listener, each reopened at once
        return [subprocess.Popen([sys.executable, "-c", HOLD_SCRIPT, str(port), str(FLOOD), "400"],
                                 stdout=subprocess.PIPE, text=True)]
    return [subprocess.Popen([sys.executable, "-c", BURN, "400"]) for _ in range(2)]  # two CPU burners


def _trials(st, keeper, watch) -> list[tuple]:
    outcomes: list[tuple] = []
    for i in range(PRESSES):
        t_start = time.monotonic()
        r = st.post("/api/sweeps", SWEEP)
        watch.started_at = t_start  # the start counts as the operator's presence (before its answer)
        if r.status_code != 202:
            outcomes.append(("no start", r.status_code, r.text[:120], ""))
            continue
        sid = r.json()["id"]
        # running, or already stopped by itself because the presence could not get through
        wait_until(lambda: st.emulator.status().state.name == "RUNNING" or st.emulator.status().estop_active
                   or st.sweep(sid)["state"] not in ("created", "running"), 60, 0.005, "the first run")
        time.sleep(0.3 + 0.05 * (i % 5))
        t_press = time.monotonic()
        path = press(st)
        wait_until(lambda: watch.latches and watch.latches[-1] > t_start, 10, 0.002, "the e-stop latched")
        t_latch = watch.latches[-1]
        # by itself: latched within 1.5 s of the operator's last evidence before it (the press was lost)
        evidence = max(keeper.last_before(t_latch), t_start)
        ended = st.wait_state(sid, {"aborted", "done", "failed"}, 60)
        outcomes.append((path, round(t_latch - t_press, 3), round(t_latch - evidence, 3), ended["reason"][:40]))
        assert st.post("/api/reset").status_code == 200
        wait_until(lambda: not st.emulator.status().estop_active, 20, 0.01, "the reset")
    return outcomes


@pytest.mark.parametrize("attack", ["flood", "burn"])
def test_under_attack_the_rig_never_runs_on_with_a_lost_press(tmp_path, attack):
    """flood: the listener flooded; burn: two CPU-burning processes beside the service."""
    with rig_stack(tmp_path, time_scale=1.0) as st:
        st.listener_url_cached = st.listener_url
        port = int(st.listener_url_cached.rsplit(":", 1)[1])
        keeper = PresenceKeeper(st.listener_url_cached, TOKEN, period_s=0.25).start()
        watch = Watch(st, keeper)
        procs = _attack(attack, port)
        try:
            outcomes = _trials(st, keeper, watch)
        finally:
            for p in procs:
                p.terminate()
                p.wait(10)
            watch.stop()
            keeper.stop()
        print(attack, "outcomes", outcomes, "worst live after the last presence", round(watch.worst_live_after_s, 3))
        assert all(o[0] != "no start" for o in outcomes), outcomes  # a reset is a reset: every trial starts
        for _path, press_to_latch_s, evidence_to_latch_s, reason in outcomes:
            stopped_by_itself = reason.startswith("e-stop: operator presence lost") and evidence_to_latch_s <= 1.5
            assert press_to_latch_s <= 0.5 or stopped_by_itself, outcomes
        # never a running rig without a fresh operator: the bound (1 s) + the monitor's look (50 ms)
        # + the e-stop's write, within 1.5 s
        assert watch.samples > 1000 and watch.worst_live_after_s <= 1.5, watch.worst_live_after_s
