"""`rig serve` with an unreachable PLC, or one that does not run the rig's program, refuses a
sweep with 409 and the reason, and stores nothing (issue 24). Before, the start was taken (202)
and failed afterwards with "client is closed; connect() first" and "e-stop not delivered"."""

from __future__ import annotations

import pytest

from rig.plc import interface as I
from rig.sim.emulator import EmulatedPlc
from tests.stack import free_port, rig_stack

pytestmark = pytest.mark.timeout(180)

SWEEP = {"frequencies_hz": [50], "commands_pct": [20], "periods": 6}


class NoPlc:
    """An address where no PLC answers (nothing listens on the port)."""

    def __init__(self):
        self.port = free_port()

    def stop(self):
        pass


def test_a_start_with_no_plc_is_refused_with_409_and_stores_nothing(tmp_path):
    with rig_stack(tmp_path, emulator=NoPlc()) as st:
        assert st.http.get("/api/health").json()["plc"]["connected"] is False
        r = st.post("/api/sweeps", SWEEP)
        assert r.status_code == 409, r.text
        detail = r.json()["detail"]
        assert "is not connected and identified" in detail and f"127.0.0.1:{st.emulator.port}" in detail, detail
        assert "nothing starts until it is" in detail
        v = st.post("/api/models", {"parameters": {"zeta": 0.3}}).json()["id"]  # a confirmation sweep too
        r = st.post("/api/sweeps", {**SWEEP, "confirms": v})
        assert r.status_code == 409 and "not connected and identified" in r.json()["detail"], r.text
        assert st.http.get("/api/sweeps").json() == []


def test_a_start_on_a_plc_with_another_program_is_refused_with_409_naming_it(tmp_path):
    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=0.0).start()
    emu.signature_override = (I.PROGRAM_VERSION + 1, I.PROGRAM_MAGIC)  # someone loaded another version
    with rig_stack(tmp_path, emulator=emu) as st:
        r = st.post("/api/sweeps", SWEEP)
        assert r.status_code == 409, r.text
        assert "does not run the rig's program" in r.json()["detail"], r.text
        assert st.http.get("/api/sweeps").json() == []
        assert emu.status().run_id == 0 and emu.outputs == (0, 0)
