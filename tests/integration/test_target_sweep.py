"""Target-amplitude sweeps (issue 29) over real TCP, SQLite and the emulated rig.

The emulated rig hides an effect the service's model does not know (valve 2 weaker, a
junction loss): the model's first command misses, and the measured run must correct it. The
measured amplitudes come from the emulator's chain (its INT tables through the emulated CPU,
its accelerometer records, the ingest), not from the planning model. With a model adopted
from a diagnosis of that rig, tests/integration/test_model_loop.py shows the runs drop to ≤ 2.
"""

from __future__ import annotations

import pytest

from tests.stack import rig_stack

GRID = {"frequencies_hz": [5, 20, 50], "amplitudes_mm": [0.2, 0.4], "periods": 6}
HIDDEN = {"valve2_gain_ratio": 0.8, "junction_loss": 0.4}


def targets_of(sweep: dict) -> dict[int, list[dict]]:
    """Each target's points in the order they ran (attempt 1, 2, ...)."""
    out: dict[int, list[dict]] = {}
    for p in sweep["points"]:
        t = p["target"]
        assert t is not None, p
        out.setdefault(t["target_index"], []).append(p)
    return {k: sorted(v, key=lambda p: p["target"]["attempt"]) for k, v in out.items()}


def check_on_target(sweep: dict, max_runs: int, tolerance_pct: float = 1.0) -> list[int]:
    """Every target reached within the tolerance in at most ``max_runs``; returns the runs per target."""
    runs = []
    for k, pts in targets_of(sweep).items():
        last = pts[-1]["target"]
        assert last["outcome"] == "reached", (k, [p["target"] for p in pts])
        assert abs(last["error_pct"]) <= tolerance_pct
        assert last["iterations"] == len(pts) <= max_runs
        for p in pts[:-1]:
            assert p["target"]["outcome"] == "corrected" and abs(p["target"]["error_pct"]) > tolerance_pct
        for p in pts:  # every run stored as usual: a whole point, single and dual, measured and simulated
            assert p["state"] == "done" and sorted(p["runs"]) == ["dual", "single"]
            assert p["measured"] is not None and p["simulated"] is not None
        runs.append(len(pts))
    return runs


def test_a_hidden_effect_is_corrected_to_within_1_pct_in_at_most_3_runs(tmp_path):
    with rig_stack(tmp_path, effects=HIDDEN, seed=3) as st:
        r = st.post("/api/sweeps", {**GRID, "label": "target, baseline model"})
        assert r.status_code == 202, r.text
        s = st.wait_state(r.json()["id"], {"done", "failed", "aborted"}, timeout=600)
        assert s["state"] == "done", s["reason"]
        runs = check_on_target(s, 3)
        assert len(runs) == 6
        # the hidden effect made the model's first command miss somewhere: the loop did work
        assert max(runs) >= 2, runs
        assert s["progress"]["total"] == len(s["points"]) == sum(runs)
        print(f"\nruns per target with the baseline model: {runs}")


def test_an_unreachable_target_is_refused_naming_the_point_and_the_limit_and_nothing_moves(tmp_path):
    with rig_stack(tmp_path, effects=HIDDEN, seed=3) as st:
        before = st.http.get("/api/sweeps").json()
        table, runs = bytes(st.emulator._wave), len(st.emulator.runs)  # the waveform DB as the CPU holds it
        r = st.post("/api/sweeps", {"frequencies_hz": [20, 50], "amplitudes_mm": [0.3, 0.8]})
        assert r.status_code == 422, r.text
        text = r.text
        assert "target 3" in text and "0.8 mm at 50 Hz" in text and "'command'" in text, text
        assert st.http.get("/api/sweeps").json() == before  # nothing stored
        assert bytes(st.emulator._wave) == table and len(st.emulator.runs) == runs  # nothing written, nothing played
        r = st.post("/api/sweeps", {"frequencies_hz": [5], "amplitudes_mm": [45.0]})
        assert r.status_code == 422 and "'stroke'" in r.text, r.text


@pytest.mark.parametrize("body,needle", [
    ({"frequencies_hz": [20], "amplitudes_mm": [0.3], "commands_pct": [50]}, "not both"),
    ({"frequencies_hz": [20]}, "not neither"),
    ({"frequencies_hz": [20], "commands_pct": [50], "valves": "single"}, "belong to a target sweep"),
    ({"frequencies_hz": [20], "amplitudes_mm": [0.3], "valves": "ideal"}, "valves"),
    ({"frequencies_hz": [20], "amplitudes_mm": [-1]}, "amplitudes_mm[0]"),
])
def test_bad_target_requests_are_422(tmp_path, body, needle):
    with rig_stack(tmp_path, seed=3) as st:
        r = st.post("/api/sweeps", body)
        assert r.status_code == 422 and needle in r.text, r.text


def test_a_command_grid_that_runs_into_the_end_stop_is_refused_and_nothing_moves(tmp_path):
    """Issue 25: the asymmetric cylinder's mean drifts over a long run; a 200-period run at 5 Hz and
    100 % reaches the end cap in the model, so the envelope check refuses the grid before anything
    is stored or played (the rig's own end-stop trip stays the last guard, not the plan)."""
    with rig_stack(tmp_path, seed=3) as st:
        before = st.http.get("/api/sweeps").json()
        table, runs = bytes(st.emulator._wave), len(st.emulator.runs)
        r = st.post("/api/sweeps", {"frequencies_hz": [5, 50], "commands_pct": [50, 100], "periods": 200})
        assert r.status_code == 422, r.text
        assert "end stop" in r.text and "5 Hz 100 %" in r.text and "50 Hz" not in r.text.split("end stop")[1].split("(")[0], r.text
        assert st.http.get("/api/sweeps").json() == before  # nothing stored
        assert bytes(st.emulator._wave) == table and len(st.emulator.runs) == runs  # nothing written, nothing played
