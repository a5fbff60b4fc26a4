"""Issue 25 item 7: a model version the simulator cannot run is refused when it is made and when it
is activated (422 naming the parameter), never printed as a 300-digit number, and a confirmation
against one stored before these checks makes the sweep's view say so instead of a 500."""

from __future__ import annotations

import math

import pytest

from rig.errors import SimulationError
from rig.model.numerics import substeps_for
from rig.model.params import DEFAULT_CONFIG, RigParams, load_params
from rig.store import Store
from rig.store import model_versions as stored
from rig.api.confirmation import confirmation
from rig.sweep.model_versions import ModelInvalid, ModelVersions

BASE = load_params(DEFAULT_CONFIG)
# each in its physical range; together too stiff for the fixed-step integrator
STIFF = {"mass": 0.01, "coulomb_friction": 5000.0}
# what the adversarial pass stored (it validated then): infinite rates
BROKEN = {"pump_flow": 1e-300, "supply_volume": 1e-300}


def _versions(tmp_path) -> tuple[Store, ModelVersions]:
    store = Store(tmp_path / "rig.db")
    return store, ModelVersions(store, BASE, lambda: None, "test")


def _stored_before_the_checks(store: Store, values: dict) -> int:
    return stored.create_version(store, label="old", source="manual", parameters=values,
                                 baseline=BASE.model_dump(mode="json"), created_by="me", software_version="old")


def test_infinite_rates_are_a_simulation_error_not_an_overflow():
    p = RigParams.model_construct(**{**BASE.model_dump(), **BROKEN})  # past validation, as an old store holds it
    with pytest.raises(SimulationError) as err:
        substeps_for(p)
    assert "too stiff" in str(err.value) and len(str(err.value)) < 200


def test_the_substeps_are_never_printed_as_a_long_number():
    with pytest.raises(SimulationError) as err:
        substeps_for(BASE.with_updates(**STIFF))
    assert "2.5e+05 RK4 substeps" in str(err.value)
    assert not any(len(w) > 12 for w in str(err.value).split())


def test_a_version_too_stiff_to_simulate_is_refused_naming_its_parameters(tmp_path):
    store, versions = _versions(tmp_path)
    with pytest.raises(ModelInvalid) as err:
        versions.create_manual({"m": 0.01, "F_c": 5000.0}, "", "me")
    msg = str(err.value)
    assert "cannot simulate" in msg and "mass = 0.01" in msg and "coulomb_friction = 5000" in msg and "too stiff" in msg
    assert [v.id for v in stored.list_versions(store)] == [0]  # nothing stored


def test_the_parameter_that_fails_alone_is_the_one_named(tmp_path):
    store, versions = _versions(tmp_path)
    base = BASE.with_updates(mass=0.01)
    versions.baseline = base  # a light rig: friction alone makes it too stiff
    with pytest.raises(ModelInvalid) as err:
        versions.create_manual({"F_c": 5000.0, "g2": 0.9}, "", "me")
    assert "(coulomb_friction = 5000)" in str(err.value) and "valve2_gain_ratio" not in str(err.value)


@pytest.mark.parametrize("values", [STIFF, BROKEN])
def test_activating_a_version_stored_before_the_checks_is_refused(tmp_path, values):
    store, versions = _versions(tmp_path)
    vid = _stored_before_the_checks(store, values)
    with pytest.raises(ModelInvalid) as err:
        versions.activate(vid, "me")
    assert f"model version {vid}" in str(err.value) and len(str(err.value)) < 400
    assert stored.active_id(store) == 0  # unchanged
    with pytest.raises(ModelInvalid):  # nor can a sweep confirm it: 422 before anything moves
        versions.for_sweep(vid)


@pytest.mark.parametrize("values", [STIFF, BROKEN])
def test_a_confirmation_against_such_a_version_says_it_is_invalid(tmp_path, values):
    store, versions = _versions(tmp_path)
    vid = _stored_before_the_checks(store, values)
    sid = store.create_sweep("s", {"frequencies_hz": [20], "commands_pct": [60], "periods": 8}, {}, "test", {},
                             model_id=0, confirms_model_id=vid)
    store.set_sweep_state(sid, "running")  # a sweep runs before it is done (rig.protocol.states)
    store.set_sweep_state(sid, "done")
    c = confirmation(store, sid, vid, BASE, "done")
    assert c["state"] == "invalid" and c["gain"] is None
    assert f"model version {vid}" in c["why"] and ("too stiff" in c["why"] or "outside" in c["why"])


def test_a_feasible_version_is_made_and_activated(tmp_path):
    store, versions = _versions(tmp_path)
    v = versions.create_manual({"F_c": 300.0, "p_s": 5e6}, "", "me")
    assert versions.activate(v["id"], "me")["active"] is True
    assert math.isclose(versions.params_of(v["id"], feasible=True).supply_pressure, 5e6)


def test_a_resimulation_waits_for_another_api_workers_lock_file(tmp_path):
    """Issue 25 item 10 across workers: the lock beside the store is an flock, so a second open of it
    (another API process, or here another open file description) keeps a re-simulation out."""
    import fcntl
    import os

    from rig.api import confirmation as conf

    db = tmp_path / "rig.db"
    fd = os.open(f"{db}.resim.lock", os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)  # "another worker" computes
    try:
        with pytest.raises(conf.ResimulationBusy, match="another API worker"):
            with conf._one_across_processes(db, 0.0):
                pass
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    with conf._one_across_processes(db, 0.0):  # free again
        assert (os.stat(f"{db}.resim.lock").st_mode & 0o777) == 0o600
