"""Close the loop (issue 12), end to end over real TCP, SQLite and the emulated rig with a hidden effect:

1. sweep 1 on the emulated rig, which hides the effect (the service is not told);
2. diagnose it (the service's diagnosis process);
3. adopt: a model version from the diagnosis, activated;
4. restart the service on the same database (versions and the active one survive) with another
   noise seed, and run the confirmation sweep 2 (``"confirms"``, the grid of sweep 1 by default).

On sweep 2, data the fit has never seen, the adopted version's worst peak-bias-gain error must be
at least 5x smaller than the baseline's and within 0.005. The truth comes from the emulator's
hidden effects (tests/diagnose_cases.py draws them), not from the code under test.
"""

from __future__ import annotations

import httpx
import pytest

from tests.diagnose_cases import Case, case_seed
from tests.stack import rig_stack
from tests.sweep_factory import draw_effects

CASES = [Case("single_junction_loss", ("junction_loss",)), Case("pair_valve_mismatch+friction", ("valve_mismatch", "friction"))]
SEED = 7


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_an_adopted_diagnosis_is_confirmed_on_a_fresh_sweep(tmp_path, case):
    effects = draw_effects(case.causes, case_seed(case, SEED))
    # 3 frequencies (leave-one-out needs 3) x 2 commands, 6 periods: the smallest sweep that tells the
    # causes apart here; with seed 7 the margins are wide (the pair: 0.189 vs 0.0009).
    grid = {"frequencies_hz": [5, 20, 50], "commands_pct": [20, 100], "periods": 6, "label": f"hidden {case.name}"}
    with rig_stack(tmp_path, effects=effects, seed=1) as st:
        sid = st.post("/api/sweeps", grid).json()["id"]
        assert st.wait_state(sid, {"done", "failed"}, timeout=300)["state"] == "done"
        r = httpx.post(f"{st.url}/api/sweeps/{sid}/diagnose", headers=st.auth, timeout=900)
        assert r.status_code == 200, r.text
        d = r.json()
        assert sorted(c["cause"] for c in d["causes"]) == sorted(case.causes), d["summary"]
        assert st.http.get(f"/api/sweeps/{sid}/diagnosis").json()["id"] == d["id"]
        r = st.post("/api/models", {"from_diagnosis": d["id"]})
        assert r.status_code == 201, r.text
        v = r.json()
        assert v["source"] == "diagnosis" and v["provenance"]["sweep_id"] == sid
        assert v["provenance"]["diagnosis_event_id"] == d["id"] and set(v["parameters"]) == set(effects)
        assert st.post(f"/api/models/{v['id']}/activate").status_code == 200
    # A restart: the versions and the active one are in the store; the emulated rig's noise is new.
    with rig_stack(tmp_path, effects=effects, seed=2) as st:
        listing = st.http.get("/api/models").json()
        assert listing["active"] == v["id"] and [x["id"] for x in listing["versions"]] == [0, v["id"]]
        r = st.post("/api/sweeps", {"confirms": v["id"], "label": "confirmation"})
        assert r.status_code == 202, r.text
        sid2 = r.json()["id"]
        s = st.wait_state(sid2, {"done", "failed"}, timeout=300)
        assert s["state"] == "done", s["reason"]
        assert s["request"]["frequencies_hz"] == grid["frequencies_hz"] and s["request"]["commands_pct"] == grid["commands_pct"]
        assert s["model_id"] == v["id"] and s["confirms"] == v["id"]
        c = s["confirmation"]
        assert c["state"] == "done" and c["model_id"] == v["id"] and c["points"] == 6
        base, model = c["baseline_error"]["peak_bias_gain_max"], c["model_error"]["peak_bias_gain_max"]
        print(f"\n{case.name}: hidden {effects}; adopted {v['parameters']}; sweep 2 worst peak-bias-gain error "
              f"baseline {base:.4f}, adopted {model:.5f} ({base / model:.0f}x)")
        assert model <= 0.005 and base >= 5 * model, c
        for k in ("amplitude_pct_max", "phase_deg_max"):
            assert c["baseline_error"][k] >= 0 and c["model_error"][k] >= 0
        g = c["gain"]["peak_bias_gain"]
        assert g["before_max"] == base and g["after_max"] == model and g["reduction_pct"] > 80
        assert len(c["gain"]["per_point"]) == 6
        worst = max(abs(p["peak_bias_gain_diff_after"]) for p in c["gain"]["per_point"])
        assert worst == pytest.approx(model)
        # The live simulation ran the adopted version: its stored figures are what version N gives again.
        p = st.http.get(f"/api/sweeps/{sid2}/points/3").json()
        again = st.http.get(f"/api/sweeps/{sid2}/points/3?model={v['id']}").json()
        assert again["model"]["summary"]["peak_bias_gain"] == pytest.approx(p["simulated"]["peak_bias_gain"], rel=1e-9)
        # A target sweep on the adopted version (issue 29): the model that knows the hidden effect
        # lands every target within 1 % in at most 2 runs (tests/integration/test_target_sweep.py:
        # the baseline needs up to 3).
        from tests.integration.test_target_sweep import GRID as TARGETS, check_on_target

        r = st.post("/api/sweeps", {**TARGETS, "label": "target, adopted model"})
        assert r.status_code == 202, r.text
        s3 = st.wait_state(r.json()["id"], {"done", "failed", "aborted"}, timeout=600)
        assert s3["state"] == "done" and s3["model_id"] == v["id"], s3["reason"]
        runs = check_on_target(s3, 2)
        print(f"runs per target with the adopted model: {runs}")
