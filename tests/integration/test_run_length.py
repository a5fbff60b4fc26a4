"""Frequencies whose N periods are not a whole number of PLC samples (issue 11, item 1).

The PLC plays round(N/(f Ts)) samples: at 15 Hz 533 samples, 0.33 ms short of 8/15 s, at
13 Hz 615 samples, 0.38 ms short; at 7, 35 and 45 Hz the rounding goes up. A record of what was
played must give a result for every one of them, through the service and through ingest.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.cli import main
from rig.model import command_table
from rig.model.metrics import analysis_window
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import SweepRun, point_reports, read_sweep, run_duration_s, run_harmonics, write_sweep
from tests.stack import rig_stack

ODD_FREQUENCIES = [15.0, 35.0, 45.0, 7.0, 13.0]
RATE = 25600.0  # the VIBXPERT's rate in the emulator


def test_the_frequencies_are_ones_the_rounding_touches():
    for f in ODD_FREQUENCIES:
        exact = 8 / (f * 1e-3)
        assert exact != round(exact)
        assert command_table(f, 60).run_samples(8) == round(exact)
    # both directions of the rounding are covered
    assert any(command_table(f, 60).run_samples(8) * 1e-3 < 8 / f for f in ODD_FREQUENCIES)
    assert any(command_table(f, 60).run_samples(8) * 1e-3 > 8 / f for f in ODD_FREQUENCIES)


@pytest.mark.parametrize("f", ODD_FREQUENCIES)
def test_the_window_lies_inside_the_played_run(f):
    played = run_duration_s(f, 8)
    t0, t1 = analysis_window(f, played, 8)
    assert t0 == pytest.approx(4 / f)
    assert t1 <= played + 1e-12
    assert t1 == pytest.approx(min(8 / f, played))
    assert t1 - t0 > (4 - 0.01) * (1 / f)  # still (nearly) the last 4 periods


def _record(f: float, amp_m: float, phase: float) -> ExportRecord:
    """Acceleration of x = amp sin(ωt + phase) from the trigger to the end of the played run.

    The record stops at the last VIBXPERT sample inside round(N/(f Ts)) PLC samples, as the
    emulated VIBXPERT's does: never later than what the PLC played.
    """
    played = run_duration_s(f, 8)
    n = int(math.floor(played * RATE + 1e-9)) + 1
    t = np.arange(n) / RATE
    w = 2 * np.pi * f
    a = -(w**2) * amp_m * np.sin(w * t + phase)
    return ExportRecord("acceleration", "m/s²", RATE, a, metadata={"Comment": f"f={f:g} Hz"})


def test_ingest_analyses_every_point_of_odd_frequencies(tmp_path):
    runs = []
    truth = {}
    for i, f in enumerate(ODD_FREQUENCIES):
        a_s, a_d = 0.4e-3 + 0.1e-3 * i, 0.7e-3 + 0.05e-3 * i
        ph_s, ph_d = -0.3 - 0.1 * i, -0.5 - 0.1 * i
        truth[f] = (a_s, a_d, ph_s, ph_d)
        runs.append(SweepRun(f"f{f:g}_single.txt", f, 60.0, "single", 8, _record(f, a_s, ph_s)))
        runs.append(SweepRun(f"f{f:g}_dual.txt", f, 60.0, "dual", 8, _record(f, a_d, ph_d)))
    write_sweep(tmp_path / "odd", runs, decimal=",")

    reports = point_reports(read_sweep(tmp_path / "odd"))
    assert [r.frequency_hz for r in reports] == ODD_FREQUENCIES
    for r in reports:
        a_s, a_d, ph_s, ph_d = truth[r.frequency_hz]
        m = r.metrics
        assert m is not None, r.frequency_hz
        # x = a sin(ωt + φ) = Re(a e^{j(φ - π/2)} e^{jωt}): the independent truth of the fit
        for run, amp, ph in ((r.single, a_s, ph_s), (r.dual, a_d, ph_d)):
            h = run_harmonics(run)
            assert h.amplitude(1) == pytest.approx(amp, rel=1e-6), r.frequency_hz
            assert h.phase_deg(1) == pytest.approx(math.degrees(ph) - 90, abs=1e-4), r.frequency_hz
            assert h.amplitude(2) < 1e-6 * amp
        # a(x̃) is taken on 400 points of a period: within cos(π/400) of the peak
        assert m.amp_single_mm == pytest.approx(a_s * 1e3, rel=5e-5)
        assert m.improvement == pytest.approx(a_d / a_s - 1, abs=1e-4)
    assert main(["import", str(tmp_path / "odd"), "--require-complete"]) == 0


def test_service_sweeps_odd_frequencies_to_done(tmp_path):
    with rig_stack(tmp_path, time_scale=0.0) as st:
        r = st.post("/api/sweeps", {"frequencies_hz": ODD_FREQUENCIES, "commands_pct": [60], "periods": 8,
                                    "label": "odd frequencies"})
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        s = st.wait_state(sid, {"done", "failed", "aborted"}, timeout=180)
        # the curves are in the point resource (the sweep resource is lean: figures only)
        curves = [st.http.get(f"/api/sweeps/{sid}/points/{i}").json() for i in range(len(s["points"]))]
    assert s["state"] == "done", s["reason"]
    assert [p["frequency_hz"] for p in s["points"]] == ODD_FREQUENCIES
    failed = [(p["frequency_hz"], p["reason"]) for p in s["points"] if p["state"] != "done"]
    assert not failed, failed
    assert s["progress"]["failed"] == 0 and s["progress"]["done"] == len(ODD_FREQUENCIES)
    for p, detail in zip(s["points"], curves):
        meas, sim = p["measured"], p["simulated"]
        for key in ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain"):
            assert math.isfinite(meas[key]) and math.isfinite(sim[key]), (p["frequency_hz"], key)
        assert meas["amp_single_mm"] > 0 and meas["amp_dual_mm"] > meas["amp_single_mm"]
        # no hidden effect: the emulated rig is the model, so measurement and model agree
        assert meas["amp_dual_mm"] == pytest.approx(sim["amp_dual_mm"], rel=2e-3), p["frequency_hz"]
        assert meas["amp_single_mm"] == pytest.approx(sim["amp_single_mm"], rel=2e-3), p["frequency_hz"]
        assert abs(meas["peak_bias_gain"] - sim["peak_bias_gain"]) < 0.01, p["frequency_hz"]
        assert len(detail["measured"]["bias_gain"]) == 400 and len(detail["simulated"]["bias_gain"]) == 400
