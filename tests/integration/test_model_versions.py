"""Model versions (issue 12): stored immutably, exactly one active, the API's rules, a restart."""

from __future__ import annotations

import sqlite3

import pytest

from rig.model.params import load_params
from rig.store import Store
from rig.store import model_versions as stored
from rig.store.errors import NotFoundError
from rig.sweep.model_versions import ModelInvalid, ModelVersions
from tests.stack import rig_stack


def _versions(tmp_path, busy=None) -> tuple[Store, ModelVersions]:
    store = Store(tmp_path / "rig.db")
    return store, ModelVersions(store, load_params(), busy or (lambda: None), "test")


def test_a_new_store_has_the_baseline_as_version_0_and_active(tmp_path):
    store, versions = _versions(tmp_path)
    listing = versions.list()
    assert listing["active"] == 0
    assert [(v["id"], v["source"], v["parameters"], v["active"]) for v in listing["versions"]] == [(0, "baseline", {}, True)]
    assert versions.params_of(0) == load_params()


def test_versions_are_immutable_and_kept(tmp_path):
    store, versions = _versions(tmp_path)
    v = versions.create_manual({"g2": 0.8}, "", "token abcd")
    assert v["parameters"] == {"valve2_gain_ratio": 0.8} and v["label"] == "valve2_gain_ratio = 0.8"
    assert v["provenance"]["created_by"] == "token abcd" and v["provenance"]["software_version"] == "test"
    assert not v["active"]  # made, not adopted
    with pytest.raises(sqlite3.IntegrityError, match="immutable"):
        store._conn.execute("UPDATE model_versions SET parameters_json = '{}' WHERE id = ?", (v["id"],))
    with pytest.raises(sqlite3.IntegrityError, match="kept"):
        store._conn.execute("DELETE FROM model_versions WHERE id = ?", (v["id"],))
    assert stored.get_version(store, v["id"]).parameters == {"valve2_gain_ratio": 0.8}


@pytest.mark.parametrize("values, words", [
    ({"valve2_gain_ratio": 3.0}, ["valve2_gain_ratio is a ratio (no unit); 3 is outside 0.2–1.5"]),
    ({"no_such": 1.0}, ["unknown model parameter 'no_such'"]),
    ({"plc_period": 2e-3}, ["plc_period", "cycle time"]),
    ({"tank_pressure": 7e6}, ["tank_pressure", "supply_pressure"]),
    ({"mass": float("nan")}, ["mass", "not a finite number"]),
    ({}, ["no parameter values"]),
])
def test_an_invalid_version_is_refused_naming_the_parameter_and_nothing_is_stored(tmp_path, values, words):
    store, versions = _versions(tmp_path)
    with pytest.raises(ModelInvalid) as err:
        versions.create_manual(values, "bad", "me")
    for w in words:
        assert w in str(err.value)
    assert [v.id for v in stored.list_versions(store)] == [0]


def test_activating_an_unknown_or_invalid_version_changes_nothing(tmp_path):
    store, versions = _versions(tmp_path)
    good = versions.create_manual({"valve2_gain_ratio": 0.85}, "good", "me")["id"]
    versions.activate(good, "me")
    with pytest.raises(Exception) as err:
        versions.activate(99, "me")
    assert "no model version 99" in str(err.value)
    # A version whose values no longer validate on today's baseline (the config changed since):
    bad = stored.create_version(store, label="old", source="manual", parameters={"tank_pressure": 5e6},
                                baseline={}, created_by="me", software_version="old")
    low_supply = ModelVersions(store, load_params().with_updates(supply_pressure=4e6), lambda: None, "test")
    with pytest.raises(ModelInvalid, match=r"not activated; the active one is unchanged\): tank_pressure = 5e\+06 Pa must be below"):
        low_supply.activate(bad, "me")
    assert stored.active_id(store) == good
    assert low_supply.one(bad)["valid"] is False and low_supply.one(good)["baseline_changed"] == ["supply_pressure"]


def test_nothing_is_made_or_activated_while_a_sweep_runs(tmp_path):
    store, versions = _versions(tmp_path, busy=lambda: 4)
    with pytest.raises(Exception, match="sweep 4 is running"):
        versions.create_manual({"valve2_gain_ratio": 0.85}, "x", "me")
    with pytest.raises(Exception, match="sweep 4 is running"):
        versions.activate(0, "me")
    assert stored.active_id(store) == 0 and len(stored.list_versions(store)) == 1


def test_versions_and_the_active_one_survive_a_restart(tmp_path):
    store, versions = _versions(tmp_path)
    a = versions.create_manual({"valve2_gain_ratio": 0.85}, "a", "me")["id"]
    b = versions.create_manual({"coulomb_friction": 150.0}, "b", "me")["id"]
    versions.activate(b, "me")
    versions.activate(a, "me")
    store.close()
    reader = Store(tmp_path / "rig.db", readonly=True)  # a reader process sees the same
    try:
        assert stored.active_id(reader) == a
        assert [(v.id, v.parameters) for v in stored.list_versions(reader)] == [
            (0, {}), (a, {"valve2_gain_ratio": 0.85}), (b, {"coulomb_friction": 150.0})]
        assert len(stored.get_version(reader, a).activated_at) == 1
        with pytest.raises(NotFoundError):
            stored.get_version(reader, 7)
    finally:
        reader.close()


def test_the_api_rules_and_a_sweep_records_the_active_version(tmp_path):
    with rig_stack(tmp_path, effects={"valve2_gain_ratio": 0.8}) as st:
        assert st.post("/api/models", {"parameters": {"g2": 0.8}}, auth=False).status_code == 401
        r = st.post("/api/models", {"parameters": {"g2": 2.0}})
        assert r.status_code == 422 and "valve2_gain_ratio is a ratio (no unit); 2 is outside 0.2–1.5" in r.json()["detail"]
        r = st.post("/api/models", {"parameters": {"m": 10**400}})  # issue 25: was a 500 (OverflowError)
        assert r.status_code == 422 and "mass = an integer of 401 digits" in r.json()["detail"], r.text
        r = st.post("/api/models", {"parameters": {"p_s": 6}})  # issue 24: a value in MPa
        assert r.status_code == 422 and "supply_pressure is in Pa; 6 is outside 1e5–5e7; did you mean 6e6?" in r.json()["detail"]
        r = st.post("/api/models", {"parameters": {"g2": "0.8"}})
        assert r.status_code == 422 and "g2 = '0.8' is not a number" in r.json()["detail"]
        assert st.post("/api/models", {"parameters": {"g2": 0.8}, "from_diagnosis": 3}).status_code == 422
        assert st.post("/api/models", {"from_diagnosis": 3}).status_code == 404
        r = st.post("/api/models", {"parameters": {"g2": 0.8}, "label": "g2 by hand"})
        assert r.status_code == 201, r.text
        vid = r.json()["id"]
        assert st.http.get(f"/api/models/{vid}").json()["label"] == "g2 by hand"
        assert st.http.get("/api/models/42").status_code == 404
        assert st.post(f"/api/models/{vid}/activate", auth=False).status_code == 401
        r = st.post("/api/models/42/activate")
        assert r.status_code == 404 and st.http.get("/api/models").json()["active"] == 0
        assert st.post(f"/api/models/{vid}/activate").json()["active"] is True
        assert st.post("/api/sweeps", {"confirms": vid}).status_code == 422  # made by hand: no grid to repeat
        assert st.post("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [60], "confirms": 0}).status_code == 422
        assert st.post("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [60], "confirms": 9}).status_code == 404
        r = st.post("/api/sweeps", {"commands_pct": [60]})
        assert r.status_code == 422 and "frequencies_hz" in r.json()["detail"]
        sid = st.post("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [60], "periods": 6}).json()["id"]
        s = st.wait_state(sid, {"done", "failed"})
        assert s["state"] == "done" and s["model_id"] == vid and s["confirms"] is None and s["confirmation"] is None
        # The live simulation ran the active version: the hidden g2 = 0.8 is modelled, so the
        # stored simulation is near the measurement; re-simulated against the baseline it is not.
        point = st.http.get(f"/api/sweeps/{sid}/points/0").json()
        again = st.http.get(f"/api/sweeps/{sid}/points/0?model={vid}").json()
        base = st.http.get(f"/api/sweeps/{sid}/points/0?model=0").json()
        assert again["model"]["table"] == "stored"
        measured = point["measured"]["peak_bias_gain"]
        assert again["model"]["summary"]["peak_bias_gain"] == pytest.approx(point["simulated"]["peak_bias_gain"], rel=1e-9)
        assert abs(point["simulated"]["peak_bias_gain"] - measured) < 0.01 < abs(base["model"]["summary"]["peak_bias_gain"] - measured)
        assert st.http.get(f"/api/sweeps/{sid}/points/0?model=77").status_code == 404


def test_no_version_is_made_or_activated_while_a_sweep_runs(tmp_path):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [60], "periods": 8}).json()["id"]
        st.wait_state(sid, {"running"})
        r = st.post("/api/models/0/activate")
        assert r.status_code == 409 and f"sweep {sid} is running" in r.json()["detail"]
        r = st.post("/api/models", {"parameters": {"g2": 0.9}})
        assert r.status_code == 409 and f"sweep {sid} is running" in r.json()["detail"]
        st.http.post("/api/estop")
        st.wait_state(sid, {"aborted"})
        assert [v["id"] for v in st.http.get("/api/models").json()["versions"]] == [0]


def test_no_model_runs_beside_a_sweep(tmp_path):
    """A re-simulation or a confirmation in the service's process would take the CPU the PLC heartbeat
    needs: while a sweep runs, a point's re-simulation is 409 and a confirmation waits."""
    with rig_stack(tmp_path, time_scale=1.0) as st:
        first = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(first, {"done"})
        running = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [60], "periods": 8}).json()["id"]
        st.wait_state(running, {"running"})
        r = st.http.get(f"/api/sweeps/{first}/points/0?model=0")
        assert r.status_code == 409 and f"sweep {running} is running" in r.json()["detail"]
        st.http.post("/api/estop")
        st.wait_state(running, {"aborted"})
        r = st.http.get(f"/api/sweeps/{first}/points/0?model=0")
        assert r.status_code == 200 and r.json()["model"]["table"] == "stored"
        # the sweep ran the baseline: re-simulated against it, the figures are the stored ones
        model, stored_sim = r.json()["model"], r.json()["simulated"]
        shared = [k for k in ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain") if k in stored_sim]
        assert len(shared) == 4
        assert {k: model["summary"][k] for k in shared} == pytest.approx({k: stored_sim[k] for k in shared}, rel=1e-9)
        assert model["curves"]["bias_gain"] == pytest.approx(stored_sim["bias_gain"], rel=1e-9, abs=1e-12)


def test_a_version_from_a_diagnosis_takes_its_fitted_parameters_and_only_from_one_that_names_causes(tmp_path):
    store, versions = _versions(tmp_path)
    sid = store.create_sweep("s", {"frequencies_hz": [5, 20], "commands_pct": [20], "periods": 8}, {}, "test", {})
    agrees = store.log_event(sid, "diagnosis", {"verdict": "agrees", "causes": [], "parameters": {}})
    with pytest.raises(ModelInvalid, match="verdict 'agrees' and names no cause: there is nothing to adopt"):
        versions.create_from_diagnosis(agrees, "me")
    fitted = {"verdict": "explained", "causes": [{"cause": "valve_mismatch"}, {"cause": "friction"}],
              "parameters": {"valve2_gain_ratio": 0.81, "coulomb_friction": 160.0}}
    did = store.log_event(sid, "diagnosis", fitted)
    v = versions.create_from_diagnosis(did, "token 12345678")
    assert v["parameters"] == fitted["parameters"] and v["source"] == "diagnosis"
    assert v["label"] == f"valve_mismatch + friction (diagnosis {did} of sweep {sid})"
    assert v["provenance"] == {"sweep_id": sid, "diagnosis_event_id": did, "created_at": v["provenance"]["created_at"],
                               "created_by": "token 12345678", "software_version": "test"}
    assert versions.default_grid(v["id"]) == {"frequencies_hz": [5, 20], "commands_pct": [20], "periods": 8}
    other = store.log_event(sid, "sweep_state", {"state": "done"})
    with pytest.raises(Exception, match=f"there is no diagnosis {other}"):
        versions.create_from_diagnosis(other, "me")
