"""Model versions as the service uses them: make, validate, activate, resolve.

The store keeps the versions (rig.store.model_versions); this module holds the rules:

- a version's values are validated by ``RigParams`` on top of the baseline config (an
  invalid one is refused with a message naming the parameter, and nothing is stored);
- ``plc_period`` is the PLC's cycle, not a model discrepancy: no version may change it;
- a version from a diagnosis takes the diagnosis' fitted parameters, and only from a
  diagnosis that names causes (verdict ``explained`` or ``partly_explained``);
- nothing is made or activated while a sweep runs (``ModelConflict``, 409);
- activating an unknown version (404) or one whose values no longer validate on today's
  baseline (422) changes nothing;
- a sweep's live simulation runs the version active when the sweep starts; a confirmation
  sweep (``confirms``) defaults to the grid of the diagnosis' sweep.

Everything a reader needs (the list, one version, the active one, the parameters of any
version) is computed from the store alone.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

from rig.errors import ConfigError, RigError
from rig.model.params import RigParams, canonical_name, check_range, make_params
from rig.store import model_versions as stored
from rig.store.errors import NotFoundError
from rig.store.store import Store
from rig.sweep.paths import NotFound
from rig.protocol.errors import SweepConflict

# Never part of a version: the PLC's cycle time is a property of the rig's program, not a fit.
FIXED_PARAMETERS = ("plc_period",)
ADOPTABLE_VERDICTS = ("explained", "partly_explained")


class ModelInvalid(RigError, ValueError):
    """A version that cannot be made or used (bad values, a diagnosis without causes): 422."""


class ModelConflict(SweepConflict):
    """Not now: a sweep runs (409)."""


@dataclass(frozen=True)
class SweepModel:
    """What a starting sweep runs against: the version's id and parameters, and the version it confirms."""

    id: int
    params: RigParams
    confirms: int | None = None


def token_label(token: str | None) -> str:
    """Who made a version: the token's fingerprint (never the token), e.g. ``token 1f2e3d4c``."""
    if not token:
        return "local"
    return "token " + hashlib.blake2b(token.encode("latin-1", "replace"), digest_size=4).hexdigest()


def _number(name: str, value, where: str) -> float:
    """A finite number in the parameter's physical range (a 400-digit integer, or 6 for 6 MPa, is a 422)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelInvalid(f"{where}: {name} = {repr(value)[:80]} is not a finite number")
    try:
        return check_range(name, value, where)
    except ConfigError as err:
        raise ModelInvalid(str(err)) from None


def check_overlay(values: dict, baseline: RigParams, where: str) -> dict[str, float]:
    """The overlay with canonical names, validated on top of ``baseline``; ModelInvalid names the parameter."""
    if not isinstance(values, dict) or not values:
        raise ModelInvalid(f"{where}: no parameter values given (version 0 is the baseline itself)")
    out: dict[str, float] = {}
    for key, value in values.items():
        try:
            name = canonical_name(str(key))
        except ConfigError as err:
            raise ModelInvalid(f"{where}: {err}") from None
        if name in FIXED_PARAMETERS:
            raise ModelInvalid(f"{where}: {name} is the PLC's cycle time, not a model parameter a version may change")
        out[name] = _number(name, value, where)
    check_feasible(baseline, out, where)
    return out


def check_feasible(baseline: RigParams, overlay: dict, where: str) -> RigParams:
    """``resolve``, then the simulator's own checks (rig.model.feasibility: substeps, stiffness, a
    short run): a version the model cannot run is a ModelInvalid naming the parameters that make it
    so (those that fail alone on the baseline; all of the version's when none does alone)."""
    from rig.model.feasibility import feasibility_problem

    params = resolve(baseline, overlay, where)
    why = feasibility_problem(params)
    if why is None:
        return params
    culprits = []
    for k, v in overlay.items():
        try:
            alone = resolve(baseline, {k: v}, where)
        except ModelInvalid:
            continue
        if feasibility_problem(alone) is not None:
            culprits.append(k)
    named = ", ".join(f"{k} = {float(overlay[k]):.4g}" for k in (culprits or overlay))
    raise ModelInvalid(f"{where}: the model cannot simulate this version ({named}): {why}")


def resolve(baseline: RigParams, overlay: dict, where: str) -> RigParams:
    """``baseline`` with ``overlay`` applied, validated by RigParams."""
    try:
        return make_params({**baseline.model_dump(), **overlay}, where=where)
    except ConfigError as err:
        raise ModelInvalid(str(err)) from None


class ModelVersions:
    """The versions of one store, against the service's baseline parameters."""

    def __init__(self, store: Store, baseline: RigParams, active_sweep: Callable[[], int | None], software_version: str):
        self.store = store
        self.baseline = baseline
        self.active_sweep = active_sweep
        self.software_version = software_version

    # ------------------------------------------------------------ reading (any process)

    def get(self, model_id: int) -> stored.ModelVersion:
        try:
            return stored.get_version(self.store, model_id)
        except NotFoundError as err:
            raise NotFound(err.detail) from None

    def params_of(self, model_id: int, feasible: bool = False) -> RigParams:
        """The parameters of a version on today's baseline (ModelInvalid if they no longer validate,
        or, with ``feasible``, if the model cannot simulate them: a version stored before that check)."""
        v = self.get(model_id)
        check = check_feasible if feasible and model_id != stored.BASELINE_ID else resolve
        return check(self.baseline, v.parameters, f"model version {model_id}")

    def view(self, v: stored.ModelVersion, active: int | None = None) -> dict:
        active = stored.active_id(self.store) if active is None else active
        out = v.as_dict()
        out["active"] = v.id == active
        base = self.baseline.model_dump(mode="json")
        # What the baseline has become since the version was made: its values then were its reference.
        out["baseline_changed"] = sorted(k for k, x in v.baseline.items() if base.get(k) != x)
        try:
            resolve(self.baseline, v.parameters, f"model version {v.id}")
            out["valid"], out["problem"] = True, None
        except ModelInvalid as err:
            out["valid"], out["problem"] = False, str(err)
        return out

    def list(self) -> dict:
        active = stored.active_id(self.store)
        return {"active": active, "versions": [self.view(v, active) for v in stored.list_versions(self.store)]}

    def one(self, model_id: int) -> dict:
        return self.view(self.get(model_id))

    # ------------------------------------------------------------ writing (the rig's process)

    def _not_while_sweeping(self, what: str) -> None:
        sid = self.active_sweep()
        if sid is not None:
            raise ModelConflict(f"sweep {sid} is running; {what} when it has ended (a sweep keeps the version it started with)")

    def create_manual(self, parameters: dict, label: str, created_by: str, source: str = "manual") -> dict:
        self._not_while_sweeping("make a model version")
        overlay = check_overlay(parameters, self.baseline, "parameters")
        label = (label or "").strip() or ", ".join(f"{k} = {v:g}" for k, v in overlay.items())
        vid = stored.create_version(self.store, label=label[:200], source=source, parameters=overlay,
                                    baseline=self.baseline.model_dump(mode="json"), created_by=created_by,
                                    software_version=self.software_version)
        return self.one(vid)

    def create_from_diagnosis(self, diagnosis_id: int, created_by: str, label: str | None = None) -> dict:
        self._not_while_sweeping("make a model version")
        sweep_id, d = self._diagnosis(diagnosis_id)
        causes = [c.get("cause") for c in d.get("causes") or []]
        if d.get("verdict") not in ADOPTABLE_VERDICTS or not causes:
            raise ModelInvalid(f"diagnosis {diagnosis_id} of sweep {sweep_id} has verdict {d.get('verdict')!r} and names "
                               "no cause: there is nothing to adopt")
        overlay = check_overlay(d.get("parameters") or {}, self.baseline, f"diagnosis {diagnosis_id}")
        label = (label or "").strip() or f"{' + '.join(causes)} (diagnosis {diagnosis_id} of sweep {sweep_id})"
        vid = stored.create_version(self.store, label=label[:200], source="diagnosis", parameters=overlay,
                                    baseline=self.baseline.model_dump(mode="json"), created_by=created_by,
                                    software_version=self.software_version, sweep_id=sweep_id,
                                    diagnosis_event_id=diagnosis_id)
        return self.one(vid)

    def _diagnosis(self, event_id: int) -> tuple[int, dict]:
        found = stored.diagnosis_event(self.store, event_id)
        if found is None:
            raise NotFound(f"there is no diagnosis {event_id} (a diagnosis' id is in GET /api/sweeps/{{id}}/diagnosis)")
        return found

    def activate(self, model_id: int, by: str) -> dict:
        """Make a version active; an unknown or invalid one changes nothing and says why."""
        self._not_while_sweeping("activate a model version")
        v = self.get(model_id)  # 404: nothing changed
        check_feasible(self.baseline, v.parameters, f"model version {model_id} (not activated; the active one is unchanged)")
        stored.activate(self.store, model_id, by)
        return self.one(model_id)

    def adopt_overlay(self, overlay: dict, label: str, by: str) -> int:
        """``rig serve --model FILE``: the version with exactly these values (made if new), activated."""
        overlay = check_overlay(overlay, self.baseline, label)
        for v in reversed(stored.list_versions(self.store)):
            if v.parameters == overlay and v.source == "file":
                vid = v.id
                break
        else:
            vid = stored.create_version(self.store, label=label[:200], source="file", parameters=overlay,
                                        baseline=self.baseline.model_dump(mode="json"), created_by=by,
                                        software_version=self.software_version)
        if stored.active_id(self.store) != vid:
            stored.activate(self.store, vid, by)
        return vid

    # ------------------------------------------------------------ sweeps

    def for_sweep(self, confirms: int | None, snapshot: dict | None = None) -> SweepModel:
        """What a starting sweep runs against: the active version (and the one it confirms, checked).
        ``snapshot`` (the sweep's config snapshot) gets the parameters that run and the version's id."""
        active = stored.active_id(self.store)
        if confirms is not None:
            if confirms == stored.BASELINE_ID:
                raise ModelInvalid("confirms: version 0 is the baseline; a confirmation compares a version with it")
            self.params_of(confirms, feasible=True)  # 404 / 422 before anything moves
        params = self.params_of(active, feasible=True)
        if snapshot is not None:
            snapshot.update(model=params.model_dump(mode="json"), model_version=active)
        return SweepModel(active, params, confirms)

    def default_grid(self, confirms: int) -> dict:
        """The grid (frequencies, commands, periods) of the sweep the version's diagnosis was made from."""
        v = self.get(confirms)
        if v.sweep_id is None:
            raise ModelInvalid(f"model version {confirms} was not made from a diagnosis, so it has no sweep whose grid "
                               "to repeat: give frequencies_hz and commands_pct")
        request = self.store.get_sweep(v.sweep_id, curves=False)["request"]
        keys = ("frequencies_hz", "commands_pct", "amplitudes_mm", "valves", "target_tolerance_pct", "target_max_runs",
                "periods")
        grid = {k: request[k] for k in keys if request.get(k) is not None}
        if request.get("amplitudes_mm") is None:  # a command sweep's request stores the target fields' defaults
            grid = {k: v for k, v in grid.items() if k in ("frequencies_hz", "commands_pct", "periods")}
        if "frequencies_hz" not in grid or not ("commands_pct" in grid or "amplitudes_mm" in grid):
            raise ModelInvalid(f"sweep {v.sweep_id} (of model version {confirms}) was imported and has no grid: "
                               "give frequencies_hz and commands_pct")
        return grid
