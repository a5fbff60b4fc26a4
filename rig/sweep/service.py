"""The rig service: one object that owns the store, the rig driver, the export inbox,
the live simulator and the sweep runner, and answers the API's questions.
"""

from __future__ import annotations

import hashlib
import io
import logging
import multiprocessing
import os
import threading
import time
import tempfile
import zipfile
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

import pydantic_core

from rig import __version__
from rig.errors import RigError
from rig.model.params import RigParams
from rig.settings import Settings
from rig.store import Store
from rig.store.errors import NotFoundError
from rig.sweep.driver import RigDriver
from rig.sweep.events import EventBus
from rig.sweep.inbox import ExportInbox
from rig.sweep.models import ModelVersions
from rig.sweep.paths import BadPath, NotFound, PathOutsideRoot, check_folder_in_root, resolve_in_root  # noqa: F401 (re-exported)
from rig.sweep.request import SweepRequest
from rig.sweep.runner import RunnerSettings, SweepConflict, SweepRunner
from rig.sweep.simulator import LiveSimulator
from rig.store.models import live_sweep
from rig.sweep.confirmation import with_model_versions
from rig.sweep.views import PointDetail, SweepView, list_item, point_detail, sweep_view

log = logging.getLogger(__name__)

def etag_of(body: bytes) -> str:
    """A strong ETag: a digest of the exact bytes sent."""
    return '"' + hashlib.blake2b(body, digest_size=12).hexdigest() + '"'


class DiagnosisInputError(RigError, ValueError):
    """The stored sweep cannot be diagnosed (too few frequencies, no runs, ...)."""


class DiagnosisFailed(RigError):
    """The diagnosis worker failed or died."""


def _diagnose_in_worker(database: str, sweep_id: int, params_json: dict) -> dict:
    """In the diagnosis process: read the sweep through a read-only store, fit, return the result.

    Errors come back as plain data (their class and text), so nothing depends on an exception
    class surviving pickling."""
    from rig.diagnose import diagnose

    try:
        store = Store(database, readonly=True)
        try:
            runs = store.sweep_runs(sweep_id)
        finally:
            store.close()
        if not runs:
            return {"__error__": "input", "message": f"sweep {sweep_id} has no measured runs to diagnose"}
        return diagnose(runs, RigParams.model_validate(params_json)).to_dict()
    except RigError as err:
        return {"__error__": "input" if isinstance(err, ValueError) else "failed", "message": str(err)}


class RigService:
    def __init__(self, settings: Settings, params: RigParams, driver: RigDriver, store: Store | None = None):
        self.settings = settings
        self.params = params
        self.driver = driver
        self.bus = EventBus()
        self.store = store or Store(settings.service.database)
        self.interrupted = self.store.mark_interrupted_on_startup()
        for sid in self.interrupted:
            log.warning("sweep %s was running when the service stopped; it is now 'interrupted'", sid)
        self.inbox = ExportInbox(settings.service.export_dir).start()
        self.simulator = LiveSimulator(params)
        s = settings.sweep
        self.runner = SweepRunner(
            self.store,
            driver,
            self.inbox,
            self.simulator,
            self.bus,
            params,
            RunnerSettings(s.export_timeout_s, s.run_timeout_factor, s.run_timeout_margin_s, s.on_point_failure,
                           recover_timeout_s=s.recover_timeout_s),
        )
        self.models = ModelVersions(self.store, params, lambda: self.runner.active_id, __version__)  # issue 12
        self._view_lock = threading.Lock()
        self._control_lock = threading.Lock()  # start, diagnose: which of them may run now
        # sweep id -> (store version + overlay, view, its JSON, its ETag); the store is the only source
        self._views: dict[int, tuple[tuple, SweepView, bytes, str]] = {}
        self._point_views: dict[tuple[int, int], tuple[str, bytes, str]] = {}  # (sweep, index) -> (version, JSON, ETag)
        self._plc_status: tuple[float, dict] | None = None
        self._diagnosis_pool: ProcessPoolExecutor | None = None
        self._diagnosing: tuple[int, float] | None = None  # (sweep id, monotonic start) of the running diagnosis

    # ------------------------------------------------------------ queries

    PLC_STATUS_TTL_S = 0.1
    ABORT_WAIT_S = 10.0  # how long an abort call waits for the sweep to have ended
    VIEW_CACHE = 16
    POINT_CACHE = 64

    def plc_status(self) -> dict:
        """The driver's status, at most 100 ms old: many pollers must not crowd the PLC's main link,
        which the runner needs for its commands."""
        with self._view_lock:
            hit = self._plc_status
            if hit is not None and time.monotonic() - hit[0] < self.PLC_STATUS_TTL_S:
                return hit[1]
        try:
            plc = self.driver.status()
        except Exception as err:  # health must answer even when the PLC does not
            plc = {"connected": False, "error": str(err)}
        with self._view_lock:
            self._plc_status = (time.monotonic(), plc)
        return plc

    def health(self) -> dict:
        plc = self.plc_status()
        return {
            "version": __version__,
            "plc": plc,
            "export_folder": self.inbox.state(),
            "active_sweep": self.runner.active_id,
            "diagnosing": self._diagnosing[0] if self._diagnosing else None,
            "interrupted_on_startup": self.interrupted,
            "event_listeners": self.bus.listener_count,
        }

    def list_sweeps(self) -> list[dict]:
        return [list_item(s).model_dump(mode="json") for s in self.store.list_sweeps()]

    def list_json(self) -> bytes:
        return pydantic_core.to_json([list_item(s) for s in self.store.list_sweeps()])

    def _version(self, sweep_id: int) -> str:
        try:
            return self.store.sweep_version(sweep_id)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None

    def _cached_view(self, sweep_id: int) -> tuple[SweepView, bytes, str]:
        """The sweep resource, built from the store once per stored change.

        The key is the store's own version of the sweep (``Store.sweep_version``), so a
        crowd of pollers costs a few index lookups each, and a reader in another process
        would see the same versions. ``unrecorded`` (an end the store refused to keep) is
        part of the key: it is the one thing the store cannot tell."""
        overlay = self.runner.unrecorded.get(sweep_id)
        key = (self._version(sweep_id), overlay, live_sweep(self.store))  # a confirmation waits for a live sweep
        with self._view_lock:
            hit = self._views.get(sweep_id)
        if hit is not None and hit[0] == key:
            return hit[1], hit[2], hit[3]
        try:
            raw = self.store.get_sweep(sweep_id, curves=False)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None
        view = sweep_view(raw, self.params.plc_period, self.stored_diagnosis(sweep_id), overlay)
        view = with_model_versions(view, self.store, self.params)  # the version it ran, its confirmation (issue 12)
        body = view.model_dump_json().encode()
        etag = etag_of(body)
        with self._view_lock:
            self._views[sweep_id] = (key, view, body, etag)
            while len(self._views) > self.VIEW_CACHE:
                self._views.pop(next(iter(self._views)))
        return view, body, etag

    def sweep(self, sweep_id: int) -> dict:
        return self._cached_view(sweep_id)[0].model_dump(mode="json")

    def sweep_json(self, sweep_id: int) -> tuple[bytes, str]:
        """The sweep resource as JSON, and its ETag."""
        _, body, etag = self._cached_view(sweep_id)
        return body, etag

    def point(self, sweep_id: int, index: int) -> PointDetail:
        try:
            return point_detail(sweep_id, self.store.get_point(sweep_id, index))
        except NotFoundError as err:
            raise NotFound(err.detail) from None

    def point_json(self, sweep_id: int, index: int) -> tuple[bytes, str]:
        """A point's resource as JSON and its ETag, built once per stored change of the sweep
        (decoding and checking 2 x 6 curves of 400 values costs ~8 ms of CPU; a hit ~0.2 ms)."""
        key = (sweep_id, index)
        version = self._version(sweep_id)
        with self._view_lock:
            hit = self._point_views.get(key)
        if hit is not None and hit[0] == version:
            return hit[1], hit[2]
        body = self.point(sweep_id, index).model_dump_json().encode()
        etag = etag_of(body)
        with self._view_lock:
            self._point_views[key] = (version, body, etag)
            while len(self._point_views) > self.POINT_CACHE:
                self._point_views.pop(next(iter(self._point_views)))
        return body, etag

    def events(self, sweep_id: int) -> list[dict]:
        self._version(sweep_id)  # 404 for an unknown id
        return self.store.events(sweep_id)

    # ------------------------------------------------------------ control

    def start_sweep(self, request: SweepRequest, confirms: int | None = None) -> int:
        settings = self.settings.model_dump(mode="json", exclude={"service": {"api_token"}})
        snapshot = {"model": self.params.model_dump(mode="json"), "service": settings}
        # the active model version (issue 12; 404/422 for a bad 'confirms'), looked up once no sweep is active
        model = lambda: self.models.for_sweep(confirms, snapshot)  # noqa: E731
        with self._control_lock:
            if self._diagnosing is not None:
                sid, t0 = self._diagnosing
                raise SweepConflict(f"a diagnosis of sweep {sid} is running (for {time.monotonic() - t0:.0f} s); "
                                    "start the sweep when it has ended (GET /api/health shows 'diagnosing')")
            return self.runner.start(request, snapshot, __version__, model=model)

    def pause(self, sweep_id: int) -> None:
        self.runner.pause(sweep_id)

    def resume(self, sweep_id: int) -> None:
        self.runner.resume(sweep_id)

    def abort(self, sweep_id: int) -> dict:
        """Outputs to 0 V at once, then wait (up to ``ABORT_WAIT_S``) until the sweep has ended and
        its end is stored, so that a start right after the answer finds no sweep running."""
        self.runner.abort(sweep_id)
        ended = self.runner.wait_ended(self.ABORT_WAIT_S)
        return {"id": sweep_id, "requested": "abort", "ended": ended, "state": self._cached_view(sweep_id)[0].state}

    def estop(self) -> dict:
        sid = self.runner.estop()
        return {"estop": True, "aborted_sweep": sid}

    def reset(self) -> None:
        if self.runner.active_id is not None:
            raise RigError("a sweep is active; abort it before resetting the PLC")
        self.driver.reset()

    # ------------------------------------------------------------ diagnosis

    def begin_diagnosis(self, sweep_id: int) -> Future:
        """Start diagnosing a stored sweep in the diagnosis process; one at a time, never beside a sweep.

        The fit keeps a core busy for seconds: in a process of its own it holds no API thread and
        no interpreter lock of the service. The result is kept in the sweep's event log (so it
        survives a restart) before the future resolves."""
        self._version(sweep_id)  # 404 for an unknown id
        with self._control_lock:
            active = self.runner.active_id
            if active is not None:
                # on the rig's machine the fit would take time from the heartbeat and the live simulation
                raise SweepConflict(f"sweep {active} is running; diagnose when no sweep runs")
            if self._diagnosing is not None:
                sid, t0 = self._diagnosing
                raise SweepConflict(f"a diagnosis of sweep {sid} is running (for {time.monotonic() - t0:.0f} s); "
                                    "one runs at a time: retry when it has ended")
            if self._diagnosis_pool is None:
                from rig.sweep.simulator import _exit_with_parent

                self._diagnosis_pool = ProcessPoolExecutor(
                    max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_exit_with_parent, initargs=(os.getpid(),))
            self._diagnosing = (sweep_id, time.monotonic())
            try:
                inner = self._diagnosis_pool.submit(
                    _diagnose_in_worker, str(self.store.path), sweep_id, self.params.model_dump(mode="json"))
            except BaseException:
                self._diagnosing = None
                raise
        outer: Future = Future()

        def finished(f: Future) -> None:
            result, error, broken = None, None, False
            try:
                result = f.result()
                if "__error__" in result:
                    cls = DiagnosisInputError if result["__error__"] == "input" else DiagnosisFailed
                    raise cls(result["message"])
                result = {"id": self.store.log_event(sweep_id, "diagnosis", result), **result}  # its id: issue 12
            except BaseException as err:  # noqa: BLE001 - handed to the caller
                error = err
                if not isinstance(err, RigError):  # the process died (BrokenProcessPool) or the like
                    broken = True
                    error = DiagnosisFailed(f"the diagnosis process failed: {type(err).__name__}: {err}")
            with self._control_lock:  # free before the caller hears: it may start a sweep at once
                self._diagnosing = None
                if broken and self._diagnosis_pool is not None:
                    self._diagnosis_pool.shutdown(wait=False, cancel_futures=True)
                    self._diagnosis_pool = None  # replaced at the next call
            if error is None:
                self.bus.publish("diagnosis_done", {"sweep_id": sweep_id, "cause": result.get("cause")})
                outer.set_result(result)
            else:
                self.bus.publish("diagnosis_done", {"sweep_id": sweep_id, "cause": None, "error": str(error)})
                outer.set_exception(error)

        inner.add_done_callback(finished)
        return outer

    def diagnose(self, sweep_id: int) -> dict:
        """Diagnose and wait for the result (for callers without an event loop)."""
        return self.begin_diagnosis(sweep_id).result()

    def full_diagnosis(self, sweep_id: int) -> dict:
        self._version(sweep_id)  # 404 for an unknown id
        d = self.stored_diagnosis(sweep_id)
        if d is None:
            raise NotFound(f"sweep {sweep_id} has no diagnosis yet (POST /api/sweeps/{sweep_id}/diagnose)")
        return d

    def stored_diagnosis(self, sweep_id: int) -> dict | None:
        found = self.store.last_event(sweep_id, "diagnosis")
        return None if found is None else {"id": found["id"], **found["payload"]}

    # ------------------------------------------------------------ sweep folders

    def export_zip(self, sweep_id: int) -> bytes:
        from rig.vibxpert.sweep_folder import write_sweep

        self._version(sweep_id)  # 404 for an unknown id
        runs = self.store.sweep_runs(sweep_id)
        if not runs:
            raise RigError(f"sweep {sweep_id} has no measured runs to export")
        buf = io.BytesIO()
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) / f"sweep_{sweep_id:04d}"
            write_sweep(folder, runs)
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(folder.iterdir()):
                    z.write(f, f"{folder.name}/{f.name}")
        return buf.getvalue()

    def resolve_in_root(self, name: str) -> Path:
        """A folder named by a client, which must stay inside the configured export root (rig.sweep.paths)."""
        return resolve_in_root(self.settings.service.export_root, name)

    def _check_folder_in_root(self, folder: Path) -> None:
        """No entry of a folder to import may lead out of the root: no symlink out, no hard link (rig.sweep.paths)."""
        check_folder_in_root(self.settings.service.export_root, folder)

    def import_folder(self, name: str) -> int:
        from rig.vibxpert.sweep_folder import read_sweep

        folder = self.resolve_in_root(name)
        self._check_folder_in_root(folder)
        sweep = read_sweep(folder)
        return self.store.import_sweep(
            f"import of {folder.name}", sweep.runs, request={"imported_from": str(folder)},
            config={"model": self.params.model_dump(mode="json")}, software_version=__version__,
        )

    def close(self) -> None:
        try:
            self.driver.safe_stop("service shutting down")
        finally:
            if self._diagnosis_pool is not None:
                self._diagnosis_pool.shutdown(wait=False, cancel_futures=True)
            self.inbox.stop()
            self.simulator.close()
            self.store.close()
