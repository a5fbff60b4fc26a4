"""POST /api/sweeps/{id}/diagnose on a sweep the service ran against an emulated rig with a hidden effect."""

import threading
import time

import httpx

from tests.stack import rig_stack


def test_service_diagnoses_a_hidden_valve_mismatch(tmp_path):
    # The service is not told about the effect: only the emulated rig has it.
    with rig_stack(tmp_path, effects={"valve2_gain_ratio": 0.8}) as st:
        body = {"frequencies_hz": [5, 20, 50], "commands_pct": [20, 100], "periods": 8, "label": "hidden g2"}
        sid = st.post("/api/sweeps", body).json()["id"]
        assert st.wait_state(sid, {"done", "failed"}, timeout=180)["state"] == "done"
        assert st.post(f"/api/sweeps/{sid}/diagnose", auth=False).status_code == 401
        # Issue 15.7: the fit runs in a process apart, one at a time, and never beside a sweep.
        box = {}
        def diagnose():  # a fresh diagnosis process imports and compiles the model first: allow for it
            box["r"] = httpx.post(f"{st.url}/api/sweeps/{sid}/diagnose", headers=st.auth, timeout=600)

        t = threading.Thread(target=diagnose, daemon=True)
        t.start()
        deadline = time.monotonic() + 60
        while st.http.get("/api/health").json()["diagnosing"] != sid:  # the API answers meanwhile
            assert time.monotonic() < deadline and t.is_alive(), "the diagnosis was never seen running"
            time.sleep(0.02)
        second = st.post(f"/api/sweeps/{sid}/diagnose")
        assert second.status_code == 409 and "one runs at a time" in second.json()["detail"], second.text
        beside = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6})
        assert beside.status_code == 409 and f"a diagnosis of sweep {sid} is running" in beside.json()["detail"]
        t.join(600)
        r = box["r"]
        assert r.status_code == 200, r.text
        d = r.json()
        assert d["cause"] == "valve_mismatch" and d["verdict"] == "explained"
        assert [c["cause"] for c in d["causes"]] == ["valve_mismatch"]
        lo, hi = d["interval"]["valve2_gain_ratio"]
        assert lo <= 0.8 <= hi
        assert d["gain"]["error_reduction_pct"] > 30
        # It is kept with the sweep and shown with it (in short; all of it at .../diagnosis).
        assert st.sweep(sid)["diagnosis"]["cause"] == "valve_mismatch"
        assert st.http.get(f"/api/sweeps/{sid}/diagnosis").json() == d
        # and the rig is free for a sweep again
        assert st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6}).status_code == 202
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
