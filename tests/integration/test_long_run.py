"""A long run completes: 5 Hz × 200 periods is 40 s of play and a record of a million samples a
run (the emulated VIBXPERT samples at 25.6 kHz). Storing that record, its harmonics, the point's
metrics and, for a target, the correction took longer than the runner's lease (1.5 s), and the
sweep thread showed no life meanwhile: "sweep runner has not shown life for 1.55 s", the
heartbeat stopped, the watchdog faulted the rig and every such run failed. The emulator runs as
fast as it can here (time scale 0), so the 40 s are emulated time, not the test's.
"""

from __future__ import annotations

import pytest

from rig.settings import SweepSettings
from tests.stack import rig_stack

pytestmark = pytest.mark.timeout(600)


@pytest.mark.serial  # the runner's lease is a wall-clock bound: decided alone, not under the suite's load
def test_a_5_hz_200_period_run_completes_and_the_lease_never_lapses(tmp_path):
    with rig_stack(tmp_path, time_scale=0.0, sweep_settings=SweepSettings(export_timeout_s=120.0)) as st:
        r = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [1], "periods": 200})
        assert r.status_code == 202, r.text
        s = st.wait_state(r.json()["id"], {"done", "failed", "aborted"}, timeout=400)
        assert s["state"] == "done", s["reason"]
        assert [p["state"] for p in s["points"]] == ["done"], s["points"][0].get("reason")
        assert st.rig.runner.lease.expired_count == 0
        assert st.emulator.status().fault is None or st.emulator.status().fault.name == "NONE"
