"""`rig diagnose --save-model` on a sweep measured on the emulated rig, then `rig simulate --model`
with the saved file (over S7, so not in tests/unit/test_model_overlay.py)."""

from __future__ import annotations

import json
import tomllib

from tests.diagnose_cases import Case, make_case_sweep
from tests.unit.test_model_overlay import rig


def test_diagnose_saves_the_fitted_model_and_simulate_uses_it(tmp_path):
    folder, effects = make_case_sweep(Case("g2", ("valve_mismatch",)), tmp_path / "sweep", 7)
    path = tmp_path / "fitted.toml"
    rc, out, err = rig("diagnose", str(folder), "--json", "--cause", "valve_mismatch", "--save-model", str(path))
    assert rc == 0, err
    d = json.loads(out)
    saved = tomllib.loads(path.read_text())
    assert saved == {"extensions": {"valve2_gain_ratio": d["parameters"]["valve2_gain_ratio"]}}
    lo, hi = d["interval"]["valve2_gain_ratio"]
    assert lo <= effects["valve2_gain_ratio"] <= hi  # the truth the emulator hid
    assert "validated error reduction" in path.read_text() and "95 % interval" in path.read_text()
    rc, out, err = rig("simulate", "--frequency", "20", "--command", "100", "--json", "--model", str(path))
    assert rc == 0, err
    assert json.loads(out)["model"]["parameters"] == saved["extensions"]


def test_save_model_on_an_agreeing_sweep_prints_the_verdict_then_that_there_is_nothing_to_save(tmp_path):
    """Issue 24: it exited 2 without the verdict."""
    folder, _ = make_case_sweep(Case("clean"), tmp_path / "sweep", 3)
    path = tmp_path / "fitted.toml"
    rc, out, err = rig("diagnose", str(folder), "--cause", "valve_mismatch", "--save-model", str(path))
    assert rc == 0, err
    assert out.startswith("verdict: agrees"), out[:300]
    assert "nothing to save" in err and str(path) in err and "no file written" in err
    assert not path.exists()
    assert "\r" not in err  # stderr is no terminal here: no progress line
