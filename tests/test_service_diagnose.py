"""POST /api/sweeps/{id}/diagnose on a sweep the service ran against an emulated rig with a hidden effect."""

import pytest

from tests.stack import rig_stack


def test_service_diagnoses_a_hidden_valve_mismatch(tmp_path):
    # The service is not told about the effect: only the emulated rig has it.
    with rig_stack(tmp_path, effects={"valve2_gain_ratio": 0.8}) as st:
        body = {"frequencies_hz": [5, 20, 50], "commands_pct": [20, 100], "periods": 8, "label": "hidden g2"}
        sid = st.post("/api/sweeps", body).json()["id"]
        assert st.wait_state(sid, {"done", "failed"}, timeout=180)["state"] == "done"
        assert st.post(f"/api/sweeps/{sid}/diagnose", auth=False).status_code == 401
        # The diagnosis runs inside the request (up to 3 causes by simulation): wait for it, bounded.
        r = st.http.post(f"/api/sweeps/{sid}/diagnose", headers=st.auth, timeout=600)
        assert r.status_code == 200, r.text
        d = r.json()
        assert d["cause"] == "valve_mismatch" and d["verdict"] == "explained"
        assert [c["cause"] for c in d["causes"]] == ["valve_mismatch"]
        lo, hi = d["interval"]["valve2_gain_ratio"]
        assert lo <= 0.8 <= hi
        assert d["gain"]["error_reduction_pct"] > 30
        # It is kept with the sweep and shown with it.
        assert st.sweep(sid)["diagnosis"]["cause"] == "valve_mismatch"
        assert st.post("/api/sweeps/999/diagnose").status_code == 404


def test_diagnosis_of_unusable_data_is_a_clear_4xx(tmp_path):
    with rig_stack(tmp_path) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        r = st.post(f"/api/sweeps/{sid}/diagnose")
        assert r.status_code == 422
        assert "frequenc" in r.json()["detail"]  # one frequency cannot separate the causes


def test_no_diagnosis_while_a_sweep_runs(tmp_path):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        first = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(first, {"done"})
        running = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [60], "periods": 8}).json()["id"]
        r = st.post(f"/api/sweeps/{first}/diagnose")
        assert r.status_code == 409 and f"sweep {running} is running" in r.json()["detail"]
        st.http.post("/api/estop")
