"""A model version judged on a fresh sweep, and a point re-simulated against any version.

Both are pure functions of what the store holds (the measured records and the INT command
tables that were sent) and the baseline parameters: no runner memory, so a reader process
answers them as the rig's process does.

The confirmation of a sweep started with ``"confirms": N`` compares, on that sweep's measured
points, the baseline (version 0) and version N: each is re-simulated from the stored tables
(the sweep's live simulation ran whichever version was active; re-running both keeps the two
on an equal footing), and the errors are those of the diagnosis (rig.diagnose.errors:
amplitude and phase of harmonic 1 per run, peak bias gain per point), so ``gain`` has the form
of the diagnosis' ``gain``. It is computed once the sweep has ended (a running sweep's CPU
belongs to the heartbeat and the live simulation) and says ``"state": "pending"`` until then.

Neither is computed while any sweep runs: the model kernels hold the interpreter lock for a
whole batch, and in the service's process that would starve the PLC heartbeat (its watchdog
trips after 500 ms). A point's re-simulation then gets 409 (``ResimulationBusy``) and a
confirmation stays ``pending``; both are there as soon as the sweep has ended.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np

from rig.errors import RigError
from rig.protocol.errors import SweepConflict
from rig.model.params import RigParams
from rig.protocol.states import LIVE_SWEEP_STATES
from rig.model.table import command_table
from rig.store import model_versions as stored
from rig.store.errors import NotFoundError, StoreError
from rig.store.writer_lock import flock_until
from rig.sweep.model_versions import ModelInvalid, check_feasible, resolve
from rig.sweep.paths import NotFound

if TYPE_CHECKING:
    from rig.model.simulate import RunSpec


class ResimulationBusy(SweepConflict):
    """No model run in the API while a sweep runs (409)."""
METRICS = ("amplitude_pct", "phase_deg", "peak_bias_gain")
PER_POINT = ("amplitude_pct_single", "amplitude_pct_dual", "phase_deg_single", "phase_deg_dual", "peak_bias_gain_diff")


def with_model_versions(view, store, baseline: RigParams):
    """The sweep view with the version its live simulation ran, the one it confirms, and the confirmation."""
    model_id, confirms = stored.sweep_models(store, view.id)
    conf = None if confirms is None else confirmation(store, view.id, confirms, baseline, view.state)
    return view.model_copy(update={"model_id": model_id, "confirms": confirms, "confirmation": conf})


def _not_yet(model_id: int, state: str, why: str) -> dict:
    return {"model_id": model_id, "state": state, "why": why, "baseline_error": None, "model_error": None, "gain": None}


def confirmation(store, sweep_id: int, model_id: int, baseline: RigParams, sweep_state: str) -> dict:
    """Baseline and version ``model_id`` against the measured points of sweep ``sweep_id``."""
    if sweep_state in LIVE_SWEEP_STATES:
        return _not_yet(model_id, "pending", "computed once the sweep has ended")
    busy = stored.live_sweep(store)
    if busy is not None:
        return _not_yet(model_id, "pending", f"computed when sweep {busy} has ended (no model runs beside a sweep)")
    try:  # a version stored before the simulator's checks were made on creation may not run
        params = check_feasible(baseline, stored.get_version(store, model_id).parameters, f"model version {model_id}")
    except ModelInvalid as err:
        return _not_yet(model_id, "invalid", str(err))
    try:
        return _confirmation(store, sweep_id, model_id, baseline, params)
    except (RigError, ArithmeticError) as err:  # never a 500 of the sweep's view, for good
        if isinstance(err, StoreError):
            raise
        why = str(err) if isinstance(err, RigError) else type(err).__name__
        return _not_yet(model_id, "failed", f"the confirmation could not be computed: {why}")


def _confirmation(store, sweep_id: int, model_id: int, baseline: RigParams, params: RigParams) -> dict:
    from rig.diagnose.errors import model_error
    from rig.diagnose.residuals import measured_runs
    from rig.diagnose.rules import reduction

    raw = store.get_sweep(sweep_id, curves=False)
    index_of = {(p["frequency_hz"], p["command_pct"]): p["index"] for p in raw["points"] if p["state"] == "done"}
    runs = [r for r in store.sweep_runs(sweep_id) if (r.frequency_hz, r.command_pct) in index_of]
    if not runs:
        return _not_yet(model_id, "no_data", "no point of the sweep was measured in full")
    try:
        mruns = measured_runs(runs, baseline)
    except RigError as err:
        return _not_yet(model_id, "failed", f"the measured runs cannot be reduced: {err}")
    tables = stored.run_tables(store, sweep_id)
    b_err = model_error(mruns, _simulate(mruns, tables, index_of, baseline))
    m_err = model_error(mruns, _simulate(mruns, tables, index_of, params))
    gain: dict = {}
    for k in METRICS:
        gain[k] = {"before_rms": b_err[f"{k}_rms"], "after_rms": m_err[f"{k}_rms"],
                   "reduction_pct": _pct(reduction(b_err[f"{k}_rms"], m_err[f"{k}_rms"])),
                   "before_max": b_err[f"{k}_max"], "after_max": m_err[f"{k}_max"],
                   "max_reduction_pct": _pct(reduction(b_err[f"{k}_max"], m_err[f"{k}_max"]))}
    gain["per_point"] = [
        {"frequency_hz": b["frequency_hz"], "command_pct": b["command_pct"],
         **{f"{k}_before": b[k] for k in PER_POINT}, **{f"{k}_after": m[k] for k in PER_POINT}}
        for b, m in zip(b_err["per_point"], m_err["per_point"])
    ]
    n_tables = sum((index_of[r.point], r.mode) in tables for r in mruns)
    return {
        "model_id": model_id, "state": "done", "why": None,
        "points": len(index_of), "runs": len(mruns),
        "tables": f"{n_tables} of {len(mruns)} runs re-simulated from the stored INT table, the rest from its rebuilt twin",
        "baseline_error": {k: v for k, v in b_err.items() if k != "per_point"},
        "model_error": {k: v for k, v in m_err.items() if k != "per_point"},
        "gain": _finite(gain),
    }


def _pct(x: float) -> float | None:
    return None if not np.isfinite(x) else 100.0 * x


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def _spec(p: RigParams, f: float, c: float, mode: str, periods: int, counts) -> RunSpec:
    # the kernel (numba) is loaded by the first re-simulation, not by every API process at its start
    from rig.model.simulate import Mode, RunSpec

    t = command_table(f, c, p.plc_period)
    table = t.counts if counts is None else np.asarray(counts, dtype=np.int16)
    return RunSpec(p, table, t.run_samples(periods), t.frequency_hz, Mode(mode), periods)


def _simulate(mruns, tables: dict, index_of: dict, p: RigParams) -> list:
    from rig.model.simulate import simulate_batch

    specs = [_spec(p, r.frequency_hz, r.command_pct, r.mode, r.periods, tables.get((index_of[r.point], r.mode)))
             for r in mruns]
    return simulate_batch(specs, raise_errors=False)


# ---------------------------------------------------------------- one point against any version

_CACHE: OrderedDict = OrderedDict()
_CACHE_LOCK = threading.Lock()
CACHE_SIZE = 64
# One re-simulation computes at a time, across the API workers too (a lock file beside the store),
# and at most RESIM_WAITING more wait for it (up
# to RESIM_WAIT_S); any further one is refused at once (409). A failure is cached like a result, so
# an <img> tag on any page cannot make the rig host compute the same failing point again.
RESIM_WAITING = 2
RESIM_WAIT_S = 30.0
_COMPUTE = threading.Lock()
_QUEUE = threading.BoundedSemaphore(RESIM_WAITING + 1)
RESIM_POLL_S = 0.05


@contextlib.contextmanager
def _one_across_processes(db_path, timeout_s: float):
    """One re-simulation at a time across every API worker of a store (``rig serve --workers N``):
    an exclusive flock on ``<database>.resim.lock`` beside the store (0600), polled until
    ``timeout_s``. Inside one process the thread lock ``_COMPUTE`` comes first, so a process holds
    at most one of these."""
    deadline = time.monotonic() + timeout_s
    if not _COMPUTE.acquire(timeout=timeout_s):
        raise ResimulationBusy(f"another re-simulation has run for over {timeout_s:g} s; retry later")
    try:
        try:
            fd = os.open(f"{db_path}.resim.lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError:  # a store in a folder this process cannot write: the process's own lock only
            yield
            return
        try:
            if not flock_until(fd, deadline, RESIM_POLL_S):
                raise ResimulationBusy(f"another API worker's re-simulation has run for over {timeout_s:g} s; "
                                       "retry later")
            try:
                yield
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
    finally:
        _COMPUTE.release()


class ResimulationFailed(RigError, ValueError):
    """The version's model cannot run this point (422); the answer is cached like a result."""


def _cached(key):
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
    if isinstance(hit, ResimulationFailed):
        raise ResimulationFailed(str(hit))
    return hit


def _keep(key, value) -> None:
    with _CACHE_LOCK:
        _CACHE[key] = value
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)


def resimulated_point(service, sweep_id: int, index: int, model_id: int) -> dict:
    """The point's resource with ``model``: its single and dual runs simulated against version
    ``model_id`` from the INT table that was sent (stored with its runs; rebuilt before them)."""
    from rig.api.views import point_detail

    store = service.store
    try:
        version = stored.get_version(store, model_id)
        point = store.get_point(sweep_id, index)
    except NotFoundError as err:
        raise NotFound(err.detail) from None
    params = resolve(service.params, version.parameters, f"model version {model_id}")
    busy = stored.live_sweep(store)
    detail = point_detail(sweep_id, point).model_dump(mode="json")
    runs = point["runs"]
    with_table = next((r for r in runs if r["has_table"]), None)
    periods = runs[0]["periods"] if runs else int(store.get_sweep(sweep_id, curves=False)["request"].get("periods", 8))
    key = (str(store.path), sweep_id, index, model_id, params.model_dump_json(), with_table and with_table["id"], periods)
    hit = _cached(key)
    if hit is None:
        if busy is not None:
            raise ResimulationBusy(f"sweep {busy} is running; points are re-simulated against other versions when it "
                                   "has ended (a model run here would take the CPU the PLC heartbeat needs)")
        if not _QUEUE.acquire(blocking=False):
            raise ResimulationBusy(f"{RESIM_WAITING + 1} re-simulations are running or waiting; one runs at a time: "
                                   "retry in a few seconds")
        try:
            with _one_across_processes(store.path, RESIM_WAIT_S):
                hit = _cached(key)  # computed by the one this call waited for
                if hit is None:
                    hit = _compute(store, point, params, version, model_id, with_table, periods, key)
        finally:
            _QUEUE.release()
    detail["model"] = hit
    return detail


def _compute(store, point, params: RigParams, version, model_id: int, with_table, periods: int, key) -> dict:
    from rig.sweep.simulator import simulate_point_from_counts

    f, c = point["frequency_hz"], point["command_pct"]
    table = command_table(f, c, params.plc_period)
    counts = store.get_run_table(with_table["id"]) if with_table else table.counts  # a StoreError is not cached
    try:
        sim = simulate_point_from_counts(params, counts, table.run_samples(periods), table.frequency_hz, periods)
    except (RigError, ArithmeticError) as err:  # SimulationError (too stiff, end stop, diverged), MetricsError
        why = str(err) if isinstance(err, RigError) else type(err).__name__
        failed = ResimulationFailed(f"model version {model_id} cannot simulate point {point['index']} "
                                    f"({f:g} Hz, {c:g} %): {why}")
        _keep(key, failed)
        raise failed from None
    hit = {"id": model_id, "label": version.label, "table": "stored" if with_table else "rebuilt",
           "summary": sim["summary"], "curves": sim["curves"]}
    _keep(key, hit)
    return hit
