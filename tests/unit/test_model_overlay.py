"""Model overlays on the command line (issue 12): ``rig diagnose --save-model``, ``rig simulate --model``,
``rig serve --model``; a bad file is one line naming the file and the key."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from rig.cli import main
from rig.model.overlay import read_overlay, write_overlay
from rig.model.params import load_params
from rig.store import Store
from rig.store import model_versions as stored
from rig.sweep.model_versions import ModelVersions


def rig(*args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


def test_an_overlay_reads_back_as_written(tmp_path):
    values = {"valve2_gain_ratio": 0.8123456789012345, "supply_pressure": 6.1e6, "coulomb_friction": 150.0}
    path = write_overlay(tmp_path / "m.toml", values, ["from a test\nwith a newline"])
    text = path.read_text()
    assert "[model]\nsupply_pressure = 6100000.0" in text and "[extensions]\nvalve2_gain_ratio = 0.8123456789012345" in text
    assert text.startswith("# from a test with a newline\n")
    assert read_overlay(path) == values


@pytest.mark.parametrize("text, words", [
    ("[model]\nnope = 1.0\n", ["[model] nope is not a model parameter"]),
    ("[extensions]\nvalve2_gain_ratio = '0.8'\n", ["[extensions] valve2_gain_ratio = '0.8' is not a finite number"]),
    ("[extensions]\nvalve2_gain_ratio = 3.0\n", ["valve2_gain_ratio is a ratio (no unit); 3 is outside 0.2–1.5"]),
    ("[model]\nplc_period = 0.002\n", ["plc_period", "cycle time"]),
    ("[sweep]\nx = 1\n", ["[sweep] is not a table of an overlay"]),
    ("[model]\nmass = \n", ["m.toml"]),
    ("# nothing\n", ["sets no parameter"]),
])
def test_simulate_with_a_bad_overlay_is_one_line_naming_file_and_key(tmp_path, text, words):
    (tmp_path / "m.toml").write_text(text)
    rc, out, err = rig("simulate", "--frequency", "20", "--command", "50", "--model", str(tmp_path / "m.toml"))
    assert rc == 2 and out == "" and "Traceback" not in err
    assert str(tmp_path / "m.toml") in err
    for w in words:
        assert w in err


def test_simulate_with_an_overlay_is_the_same_as_setting_its_values(tmp_path):
    write_overlay(tmp_path / "m.toml", {"junction_loss": 1.0})
    rc, out, err = rig("simulate", "--frequency", "20", "--command", "100", "--valves", "dual", "--json",
                       "--model", str(tmp_path / "m.toml"))
    assert rc == 0, err
    with_file = json.loads(out)
    rc, out, _ = rig("simulate", "--frequency", "20", "--command", "100", "--valves", "dual", "--json", "--set", "zeta=1.0")
    assert with_file["runs"] == json.loads(out)["runs"]
    assert with_file["model"] == {"file": str(tmp_path / "m.toml"), "parameters": {"junction_loss": 1.0}}
    assert with_file["runs"]["dual"]["h1_amp_mm"] < 1.40  # 1.454 mm without the tee loss


def test_serve_refuses_a_bad_overlay_before_it_starts(tmp_path, monkeypatch):
    monkeypatch.setenv("RIG_API_TOKEN", "test-token-0123456789")
    (tmp_path / "m.toml").write_text("[extensions]\nzeta = 1.0\n")  # a symbol, not a parameter name
    rc, _, err = rig("serve", "--model", str(tmp_path / "m.toml"), "--db", str(tmp_path / "rig.db"),
                     "--export-dir", str(tmp_path / "exports"), "--port", "1")
    assert rc == 2 and "[extensions] zeta is not a model parameter" in err and str(tmp_path / "m.toml") in err
    assert not (tmp_path / "rig.db").exists()  # nothing started


def test_serve_model_makes_the_file_the_active_version_once(tmp_path):
    store = Store(tmp_path / "rig.db")
    versions = ModelVersions(store, load_params(), lambda: None, "test")
    a = versions.adopt_overlay({"valve2_gain_ratio": 0.8}, "file m.toml", "rig serve --model")
    assert stored.active_id(store) == a and stored.get_version(store, a).source == "file"
    versions.activate(0, "me")
    # the same file again (a restart): the same version, active again; no duplicate
    assert versions.adopt_overlay({"valve2_gain_ratio": 0.8}, "file m.toml", "rig serve --model") == a
    assert stored.active_id(store) == a and len(stored.list_versions(store)) == 2
