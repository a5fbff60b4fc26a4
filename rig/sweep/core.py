"""The rig process's side of the service: the one object that owns the writable store, the rig
driver (the PLC client with its heartbeat), the export inbox, the live simulator, the sweep
runner and the diagnosis worker, and carries out the commands of the wire protocol
(rig.protocol.wire). It serves no reads: the API processes read the store themselves.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

from rig import __version__
from rig.errors import RigError
from rig.model.params import RigParams
from rig.protocol.errors import DiagnosisInputError
from rig.protocol.events import LogKind
from rig.protocol.wire import ABORT_WAIT_S
from rig.settings import Settings
from rig.store import Store
from rig.store.errors import NotFoundError
from rig.protocol import wire
from rig.sweep.driver import RigDriver
from rig.sweep.events import StoreEventLog
from rig.sweep.inbox import ExportInbox
from rig.sweep.model_versions import ModelVersions
from rig.sweep.paths import NotFound, check_folder_in_root, resolve_in_root
from rig.protocol.request import SweepRequest
from rig.sweep.runner import RunnerSettings, SweepConflict, SweepRunner
from rig.sweep.simulator import LiveSimulator, _exit_with_parent, close_pool
from rig.sweep.unrecorded import UnrecordedEnds, unrecorded_path

log = logging.getLogger(__name__)

INTERRUPT_WAIT_S = 10.0  # how long a stop of the rig process waits for the active sweep's end to be stored


def chain_not_proven(store: Store) -> str | None:
    """Why the store's last commissioning does not prove the e-stop chain, or None when it does."""
    from rig.store.commissioning import get_commissioning

    latest = store.latest_commissioning()
    if latest.get("id") is None:
        return "this store has no commissioning record"
    stages = get_commissioning(store, latest["id"])["report"].get("stages", [])
    chain = next((s for s in stages if s.get("name") == "chain"), None)
    if chain is None:
        return f"commissioning record {latest['id']} has no e-stop chain stage"
    if chain.get("passed") is not True:
        return f"commissioning record {latest['id']}'s e-stop chain stage did not pass ({chain.get('reason') or 'not run'})"
    return None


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


def runner_settings(settings: Settings) -> RunnerSettings:
    s = settings.sweep
    return RunnerSettings(s.export_timeout_s, s.run_timeout_factor, s.run_timeout_margin_s, s.on_point_failure,
                          recover_timeout_s=s.recover_timeout_s, lease_s=s.lease_s, step_timeout_s=s.step_timeout_s,
                          presence_timeout_s=s.presence_timeout_s)


class RigCore:
    def __init__(self, settings: Settings, params: RigParams, driver: RigDriver, store: Store | None = None):
        self.settings = settings
        self.params = params
        self.driver = driver
        self.store = store or Store(settings.service.database)
        self.interrupted = self.store.mark_interrupted_on_startup()
        for sid in self.interrupted:
            log.warning("sweep %s was running when the rig process stopped; it is now 'interrupted'", sid)
        self.unrecorded = UnrecordedEnds(unrecorded_path(self.store.path))
        self.unrecorded.clear()  # what it held is settled in the store now (interrupted)
        self.bus = StoreEventLog(self.store)
        self.inbox = ExportInbox(settings.service.export_dir).start()
        self.simulator = LiveSimulator(params)
        self.runner = SweepRunner(self.store, driver, self.inbox, self.simulator, self.bus, params,  # type: ignore[arg-type]
                                  runner_settings(settings))
        self.runner.unrecorded = self.unrecorded  # type: ignore[assignment]
        self._control_lock = threading.Lock()  # start, diagnose: which of them may run now
        self._diagnosis_pool: ProcessPoolExecutor | None = None
        self._diagnosing: tuple[int, float] | None = None  # (sweep id, monotonic start) of the running diagnosis
        # the e-stop listener's state, for an attended start: None when it serves (set by rig.sweep.rig_process)
        self.presence_path: Callable[[], str | None] | None = None
        self.models = ModelVersions(self.store, params, lambda: self.runner.active_id, __version__)

    # ------------------------------------------------------------ the wire protocol

    def handle(self, command) -> object:
        """Carry out one command of the wire protocol; its result is a record or plain data."""
        if isinstance(command, wire.StatusQuery):
            return self.status()
        if isinstance(command, wire.StartSweep):
            return wire.StartResult(id=self.start_sweep(command.request, command.confirms, command.deadline_unix))
        if isinstance(command, wire.CreateModel):
            if command.from_diagnosis is not None:
                return self.models.create_from_diagnosis(command.from_diagnosis, command.created_by, command.label)
            return self.models.create_manual(command.parameters or {}, command.label, command.created_by)
        if isinstance(command, wire.ActivateModel):
            return self.models.activate(command.model_id, command.by)
        if isinstance(command, wire.AdoptModelFile):
            return {"id": self.models.adopt_overlay(command.overlay, command.label, command.by)}
        if isinstance(command, wire.SweepCommand):
            if command.op == "pause":
                self.runner.pause(command.sweep_id)
                return {"id": command.sweep_id, "requested": "pause"}
            if command.op == "resume":
                self.runner.resume(command.sweep_id)
                return {"id": command.sweep_id, "requested": "resume"}
            return self.abort(command.sweep_id)
        if isinstance(command, wire.ResetPlc):
            self.reset()
            return {"reset": True}
        if isinstance(command, wire.DiagnoseSweep):
            return self.diagnose(command.sweep_id)
        if isinstance(command, wire.ImportFolder):
            return wire.StartResult(id=self.import_folder(command.folder))
        raise RigError(f"the rig process does not know the command {command!r}")

    def status(self) -> wire.RigStatus:
        try:
            plc = self.driver.status()
        except Exception as err:  # health must answer even when the PLC does not
            plc = {"connected": False, "error": str(err)}
        plc["lease_age_s"] = self.runner.lease.age_s()
        return wire.RigStatus(pid=os.getpid(), plc=plc, export_folder=self.inbox.state(),
                              presence=self.runner.presence.info(),
                              active_sweep=self.runner.active_id,
                              diagnosing=self._diagnosing[0] if self._diagnosing else None,
                              interrupted_on_startup=self.interrupted)

    # ------------------------------------------------------------ control

    def _exists(self, sweep_id: int) -> None:
        try:
            self.store.sweep_version(sweep_id)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None

    def start_sweep(self, request: SweepRequest, confirms: int | None = None, deadline_unix: float | None = None) -> int:
        snapshot = {"model": self.params.model_dump(mode="json"),
                    "service": self.settings.model_dump(mode="json", exclude={"service": {"api_token"}})}
        # the active model version (404/422 for a bad 'confirms'), looked up once no sweep is active
        model = lambda: self.models.for_sweep(confirms, snapshot)  # noqa: E731
        self.check_attendance(request)
        with self._control_lock:
            if self._diagnosing is not None:
                sid, t0 = self._diagnosing
                raise SweepConflict(f"a diagnosis of sweep {sid} is running (for {time.monotonic() - t0:.0f} s); "
                                    "start the sweep when it has ended (GET /api/health shows 'diagnosing')")
            return self.runner.start(request, snapshot, __version__, model=model, deadline_unix=deadline_unix)

    def check_attendance(self, request: SweepRequest) -> None:
        """An attended sweep needs a path for its operator's presence; an unattended one, a proven chain.

        Unattended: the last commissioning record must have passed with its e-stop chain stage
        (the hardwired chain, which stops the rig without any software); the emulator's chain is
        software and needs none (``[sweep] emulated_chain``, set by rig demo and the tests only)."""
        if request.unattended:
            if self.settings.sweep.emulated_chain:
                return
            missing = chain_not_proven(self.store)
            if missing is not None:
                raise SweepConflict(f"an unattended sweep needs the hardwired e-stop chain proven at the last "
                                    f"commissioning: {missing}. Run `rig commission` (its chain stage), or start the "
                                    "sweep attended (keep POST /presence going, as the dashboard does)")
            return
        problem = self.presence_path() if self.presence_path is not None else \
            "this rig process has no e-stop listener to hear the operator's presence on"
        if problem is not None:
            raise SweepConflict(f"an attended sweep needs its operator's presence messages (POST /presence on the "
                                f"e-stop listener), and {problem}; free the listener's port, or start the sweep "
                                "unattended where the chain is proven")

    def abort(self, sweep_id: int) -> wire.AbortResult:
        """Outputs to 0 V at once, then wait (up to ``ABORT_WAIT_S``) until the sweep has ended and
        its end is stored, so that a start right after the answer finds no sweep running."""
        self.runner.abort(sweep_id)
        ended = self.runner.wait_ended(ABORT_WAIT_S)
        return wire.AbortResult(id=sweep_id, requested="abort", ended=ended)

    def estop_now(self) -> wire.EstopResult:
        """The e-stop channel's act: the PLC's e-stop first, then the active sweep told to end."""
        return wire.EstopResult(estop=True, aborted_sweep=self.runner.estop_now())

    def estop_after(self, result: wire.EstopResult) -> None:
        self.runner.estop_published(result.aborted_sweep)

    def estop(self) -> dict:
        result = self.estop_now()
        self.estop_after(result)
        return result.model_dump()

    def reset(self) -> None:
        """A person's reset (the one call that clears an e-stop or a fault a person must look at).
        Refused while a run may be in flight; a paused sweep waits at a point boundary with the
        outputs at 0, so a reset there lets its resume go on."""
        active = self.runner.active_id
        if active is not None and not self.runner.is_paused(active):
            raise RigError(f"sweep {active} is running; pause or abort it before resetting the PLC")
        self.driver.reset()
        self.runner.estop_cleared()  # the next e-stop is published again (rig.sweep.runner.estop_published)

    # ------------------------------------------------------------ diagnosis

    def diagnose(self, sweep_id: int) -> dict:
        """Diagnose a stored sweep in the diagnosis process and wait; one at a time, never beside a sweep.

        The fit keeps a core busy for seconds: in a process of its own it holds no thread and no
        interpreter lock of the rig process. The result is kept in the sweep's event log (so it
        survives a restart) before the answer goes back."""
        self._exists(sweep_id)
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
        result, error, broken = None, None, False
        try:
            result = inner.result()
            if "__error__" in result:
                cls = DiagnosisInputError if result["__error__"] == "input" else DiagnosisFailed
                raise cls(result["message"])
            result = {"id": self.store.log_event(sweep_id, LogKind.diagnosis, result), **result}
        except BaseException as err:  # noqa: BLE001 - handed to the caller
            error = err
            if not isinstance(err, RigError):  # the process died (BrokenProcessPool) or the like
                broken = True
                error = DiagnosisFailed(f"the diagnosis process failed: {type(err).__name__}: {err}")
        dead = None
        with self._control_lock:  # free before the caller hears: it may start a sweep at once
            self._diagnosing = None
            if broken and self._diagnosis_pool is not None:
                dead, self._diagnosis_pool = self._diagnosis_pool, None  # replaced at the next call
        if dead is not None:
            close_pool(dead)  # joined, outside the lock: a stop right after leaves no semaphore behind
        if error is None:
            assert result is not None
            self.bus.publish("diagnosis_done", {"sweep_id": sweep_id, "cause": result.get("cause")})
            return result
        self.bus.publish("diagnosis_done", {"sweep_id": sweep_id, "cause": None, "error": str(error)})
        raise error

    # ------------------------------------------------------------ sweep folders

    def import_folder(self, name: str) -> int:
        from rig.vibxpert.sweep_folder import read_sweep

        root = self.settings.service.export_root
        folder = resolve_in_root(root, name)
        check_folder_in_root(root, folder)
        sweep = read_sweep(folder)
        try:
            return self.store.import_sweep(
                f"import of {folder.name}", sweep.runs, request={"imported_from": str(folder)},
                config={"model": self.params.model_dump(mode="json")}, software_version=__version__,
            )
        except ValueError as err:  # the store's own checks of names and values: the folder's fault, a 422
            if isinstance(err, RigError):
                raise
            from rig.vibxpert.errors import SweepFolderError

            raise SweepFolderError(str(folder), None, str(err)) from None

    def close(self, reason: str = "the rig process stopped") -> None:
        """Outputs to 0 V; the active sweep ends ``interrupted`` with ``reason`` (its end stored
        before the store closes, so no late write meets a closed store); then close everything."""
        try:
            self.driver.safe_stop("rig process shutting down")
            try:
                self.runner.interrupt(reason, INTERRUPT_WAIT_S)
            except Exception as err:  # noqa: BLE001 - the outputs are at 0 V; the next start marks it
                log.warning("could not end the active sweep before the stop: %s", err)
        finally:
            if self._diagnosis_pool is not None:
                close_pool(self._diagnosis_pool)
                self._diagnosis_pool = None
            self.runner.presence.close()
            self.inbox.stop()
            self.simulator.close()
            self.store.close()
