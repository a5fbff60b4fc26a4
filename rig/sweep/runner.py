"""Orchestration of one sweep: for each point a single-valve run, then a dual-valve run.

The runner owns a worker thread. Per point it
1. builds the INT table and hands it to the live simulator (another process),
2. uploads it to both valves and verifies it (the driver),
3. plays the single run, waits for its export, stores the raw record,
4. the same for the dual run,
5. computes the measured metrics, collects the simulated ones (ready by then)
   and stores both, then publishes the point.

Pause and resume take effect at point boundaries. Abort is a safe stop at
once (outputs to 0 V); the partial sweep is kept and marked ``aborted``.
Any failure of a point puts the outputs to 0 V first, then marks the point
``failed`` with the reason; the sweep goes on after the rig has recovered
(link back, CPU in RUN, reset; ``recover_timeout_s``) or stops
(``on_point_failure``). The recovery clears only what the host may clear itself; an e-stop
or a fault a person must look at ends the sweep until a person's reset. A start, a resume
and every point first ask the driver (``check_ready``): nothing moves while the PLC is not
connected and identified, or reports an e-stop or a fault. A store failure (disk full, read-only) always stops
the sweep: what is measured could not be kept. An unexpected exception stops
the sweep as ``failed`` with outputs at 0 V. Nothing measured is held only in memory: each run's
record is committed as soon as it is ingested.

What the sweep thread computes or stores between the PLC's waits (a run's record, its harmonics,
the point's metrics, a target's correction) runs as a *step* (``_step``): in a thread of its own,
while the sweep thread waits for it and shows life every 100 ms, as it does for the model's
result. A 5 Hz run of 200 periods has a record of a million samples, and handling it took longer
than the lease; a step that takes longer than ``step_timeout_s`` is given up, naming it, and ends
the sweep: the lease is kept alive for a slow step, never for ever for a hung one.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field

from rig.errors import RigError
from rig.protocol.errors import SweepConflict
from rig.protocol.states import TERMINAL_SWEEP_STATES
from rig.model.metrics import point_metrics
from rig.model.params import RigParams
from rig.model.table import command_table
from rig.store.errors import StoreError
from rig.sweep.driver import RigDriver
from rig.sweep.events import EventBus
from rig.sweep.inbox import ExportInbox
from rig.sweep.lease import DEFAULT_BOUND_S as DEFAULT_LEASE_S
from rig.sweep.lease import Lease
from rig.sweep.presence import DEFAULT_TIMEOUT_S as DEFAULT_PRESENCE_S
from rig.sweep.presence import Presence
from rig.protocol.request import SweepRequest
from rig.sweep.simulator import LiveSimulator
from rig.sweep.targets import CommandQueue, TargetQueue, check_command_grid, plan_targets
from rig.vibxpert.sweep_folder import SweepRun, run_harmonics

log = logging.getLogger(__name__)


class StepTimeout(FutureTimeout):
    """A step of the sweep thread gave no result within its bound (``_result``'s timeout)."""


class _Abort(Exception):
    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class Progress:
    sweep_id: int
    total: int
    done: int = 0
    failed: int = 0
    point_index: int | None = None
    frequency_hz: float | None = None
    command_pct: float | None = None
    run: str | None = None
    started: float = field(default_factory=time.monotonic)
    run_seconds_done: float = 0.0  # nominal rig time of finished points
    run_seconds_total: float = 0.0
    paused: bool = False

    def eta_s(self) -> float | None:
        """Seconds left, by the rule of the stored sweep's view (rig.sweep.eta)."""
        from rig.sweep.eta import eta_s

        finished = self.done + self.failed
        return eta_s(time.monotonic() - self.started, self.run_seconds_done, finished,
                     max(self.run_seconds_total - self.run_seconds_done, 0.0), max(self.total - finished, 0))

    def as_dict(self) -> dict:
        eta = self.eta_s()
        return {
            "done": self.done,
            "failed": self.failed,
            "total": self.total,
            "eta_s": None if eta is None else round(eta, 1),
            "current": None
            if self.point_index is None
            else {"index": self.point_index, "frequency_hz": self.frequency_hz, "command_pct": self.command_pct, "run": self.run},
        }


class StartTooLate(SweepConflict):
    """A start whose caller's wait ended while the model planned it: refused, nothing created."""


@dataclass
class RunnerSettings:
    export_timeout_s: float = 30.0  # after the run is done
    run_timeout_factor: float = 3.0  # x nominal run time (at time scale 1), plus homing margin
    run_timeout_margin_s: float = 20.0
    on_point_failure: str = "continue"  # or "stop"
    simulation_timeout_s: float = 120.0
    recover_timeout_s: float = 30.0  # after a failed point: wait this long for the link and RUN, then reset
    lease_s: float = DEFAULT_LEASE_S  # the heartbeat stops when the sweep's loop has not shown life for this long
    presence_timeout_s: float = DEFAULT_PRESENCE_S  # an attended sweep e-stops when its operator is not heard for this long
    step_timeout_s: float = 60.0  # a step (a record stored, its harmonics, a target's correction) at most


class SweepRunner:
    def __init__(
        self,
        store,
        driver: RigDriver,
        inbox: ExportInbox,
        simulator: LiveSimulator,
        bus: EventBus,
        params: RigParams,
        settings: RunnerSettings | None = None,
    ):
        self.store = store
        self.driver = driver
        self.inbox = inbox
        self.simulator = simulator
        self.bus = bus
        self.params = params
        self.settings = settings or RunnerSettings()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._progress: Progress | None = None
        self._resume = threading.Event()
        self._resume.set()
        self._abort = threading.Event()
        self._abort_reason = ""
        self._abort_state = "aborted"  # how an abort ends the sweep: "interrupted" when the service stops
        self._abort_at: float | None = None  # monotonic time of the abort or e-stop of the active sweep
        # sweeps whose end the store refused to record (read-only, full): state and reason, for the API
        # (rig.sweep.unrecorded keeps them in a file beside the store, for the API processes)
        self.unrecorded: dict[int, tuple[str, str]] = {}
        self._sim_params: RigParams | None = None  # the model version the active sweep runs (None: self.params)
        self._estop_latch_lock = threading.Lock()
        self._estop_latched = False  # an e-stop was published and no reset or start since (estop_published)
        self.estops_coalesced = 0
        # The heartbeat's lease (rig.sweep.lease): the sweep thread holds it and stamps it from its loop
        # and from inside every wait; the driver's heartbeat asks it before each beat.
        self.lease = Lease(self.settings.lease_s)
        self.on_tick: Callable[[], None] | None = None  # test hook: called in the sweep thread's waits
        # The operator's presence (rig.sweep.presence): an attended sweep e-stops when it lapses, and
        # the heartbeat beats only while both the lease and the presence hold.
        self.presence = Presence(self.settings.presence_timeout_s, on_lapse=self._presence_lapsed)
        bind = getattr(driver, "bind_lease", None)
        if bind is not None:
            bind(self._may_beat, self.tick)

    def _may_beat(self) -> bool:
        """The heartbeat's gate: the sweep's loop is alive and, for an attended sweep, its operator too."""
        lease = self.lease.alive()
        return self.presence.alive() and lease

    def _presence_lapsed(self, sweep_id: int, reason: str) -> None:
        """The presence monitor's act: an e-stop with the lapse as its reason (latched: a person resets)."""
        if self.active_id != sweep_id or self._abort.is_set():
            return  # ended, or ending (its outputs at 0 V already): a reset meanwhile must not be undone
        self._publish("presence_lost", {"sweep_id": sweep_id, "reason": reason})
        try:
            sid = self.estop_now(reason)
        except Exception:  # noqa: BLE001 - the heartbeat's gate is shut: the watchdog zeroes the outputs
            log.exception("sweep %s: the e-stop after the presence lapse failed; the watchdog stops the rig", sweep_id)
            return
        self.estop_published(sid)

    # ------------------------------------------------------------ control (any thread)

    @property
    def active_id(self) -> int | None:
        with self._lock:
            if self._thread is not None and self._thread.is_alive() and self._progress is not None:
                return self._progress.sweep_id
            return None

    def progress(self, sweep_id: int) -> dict | None:
        with self._lock:
            p = self._progress
            if p is None or p.sweep_id != sweep_id:
                return None
            return p.as_dict()

    def start(self, request: SweepRequest, config_snapshot: dict, software_version: str, model=None,
              deadline_unix: float | None = None) -> int:
        """``model``: a callable giving the rig.sweep.model_versions.SweepModel to run (the version the live simulation
        runs, recorded with the sweep), called once no other sweep is active.

        A target sweep (``amplitudes_mm``) is planned on that version first: a target the rig
        cannot reach refuses the request (SweepRequestError, a 422) before anything is stored
        or written to the PLC."""
        points = request.points()
        with self._lock:
            self._check_idle()
            model = model() if model is not None else None
            self.driver.check_ready()  # in the rig process: the API's view of the PLC may be stale
        # the model's inversion takes a second or so a target: outside the lock, which status reads take
        # the envelope check (the end stop over the whole run) likewise, for a command grid
        params = model.params if model is not None else self.params
        plans = plan_targets(params, request) if request.is_target else None
        if plans is None:
            check_command_grid(params, request)
        with self._lock:
            self._check_idle()
            self.driver.check_ready()  # again: an e-stop may have come while the model ran
            if deadline_unix is not None and time.time() > deadline_unix:
                raise StartTooLate(f"the model's check of this grid outlasted the caller's wait "
                                   f"({time.time() - deadline_unix:.1f} s past it): nothing was started; "
                                   "use a smaller grid or fewer periods")
            identity = {**self._identity(), "commissioning": self.store.latest_commissioning()}  # the rig's last check
            sweep_id = self.store.create_sweep(
                request.label, request.model_dump(), config_snapshot, software_version, identity,
                **({"model_id": model.id, "confirms_model_id": model.confirms} if model is not None else {}),
            )
            self._sim_params = model.params if model is not None else None
            queue: CommandQueue | TargetQueue
            if plans is not None:
                point_ids = self.store.add_points(sweep_id, [(p.frequency_hz, p.command_pct) for p in plans])
                queue = TargetQueue(self.store, sweep_id, request, self._sim_params or self.params, plans, point_ids)
            else:
                point_ids = self.store.add_points(sweep_id, points)  # one transaction: all or none
                queue = CommandQueue(points, point_ids)
            prog = Progress(sweep_id, len(points))
            prog.run_seconds_total = sum(self._nominal_point_s(f, request.periods) for f, _ in points)
            self._progress = prog
            self.estop_cleared()  # the PLC runs again: a new e-stop is news
            if request.unattended:
                self.presence.disarm()
            else:
                self.presence.arm(sweep_id)
            self._abort.clear()
            self._abort_state = "aborted"
            self._abort_at = None
            self._resume.set()
            self._thread = threading.Thread(
                target=self._main, args=(sweep_id, request, queue), name=f"sweep-{sweep_id}", daemon=True
            )
            self._thread.start()
        self._publish("sweep_created", {"sweep_id": sweep_id, "total": len(points), "label": request.label})
        return sweep_id

    def _check_idle(self) -> None:
        """Refuse a start while another sweep is active (called with the lock held)."""
        if self._thread is not None and self._thread.is_alive():
            if self._abort.is_set():
                ago = time.monotonic() - (self._abort_at or time.monotonic())
                raise SweepConflict(f"sweep {self._progress.sweep_id} is ending (abort requested {ago:.1f} s ago; "
                                    "its outputs are at 0 V); retry in 1 s")
            raise SweepConflict(f"sweep {self._progress.sweep_id} is still {self._state_word()}; abort it or wait")

    def is_paused(self, sweep_id: int) -> bool:
        """The sweep waits at a point boundary (no run in flight, outputs at 0)."""
        with self._lock:
            p = self._progress
            return p is not None and p.sweep_id == sweep_id and p.paused and not self._resume.is_set()

    def _state_word(self) -> str:
        return "paused" if self._progress and self._progress.paused else "running"

    def _require_active(self, sweep_id: int) -> None:
        if self.active_id != sweep_id:
            raise SweepConflict(f"sweep {sweep_id} is not running")

    def pause(self, sweep_id: int) -> None:
        self._require_active(sweep_id)
        self._resume.clear()
        self._publish("pause_requested", {"sweep_id": sweep_id})

    def resume(self, sweep_id: int) -> None:
        self._require_active(sweep_id)
        self.driver.check_ready()  # a resume never clears an e-stop or a fault
        self._resume.set()
        self._publish("resume_requested", {"sweep_id": sweep_id})

    def abort(self, sweep_id: int, reason: str = "aborted by the operator") -> None:
        self._require_active(sweep_id)
        self._abort_reason = reason
        self._abort_at = time.monotonic()
        self._abort.set()
        self._resume.set()
        # Safe stop now, not at the next point boundary.
        self.driver.safe_stop(reason)
        self._publish("abort_requested", {"sweep_id": sweep_id, "reason": reason})

    def interrupt(self, reason: str, timeout: float) -> int | None:
        """The service is stopping (SIGINT, SIGTERM): outputs to 0 V now, and the active sweep (if
        any) ends ``interrupted`` with ``reason``, its unfinished point ``incomplete``; wait up to
        ``timeout`` for that end to be stored. An abort or e-stop already under way keeps its word.
        Returns the sweep's id, or None when none was active."""
        sid = self.active_id
        if sid is None:
            return None
        if not self._abort.is_set():
            self._abort_state = "interrupted"
            self._abort_reason = reason
            self._abort_at = time.monotonic()
            self._abort.set()
            self._resume.set()
        self.driver.safe_stop(reason)
        self._publish("abort_requested", {"sweep_id": sid, "reason": reason})
        if not self.wait_ended(timeout):
            log.warning("sweep %s did not end within %g s of the stop; the next start marks it interrupted", sid, timeout)
        return sid

    def estop(self) -> int | None:
        """Outputs to 0 V first, then end the active sweep (if any) as aborted."""
        sid = self.estop_now()
        self.estop_published(sid)
        return sid

    def estop_now(self, reason: str = "e-stop") -> int | None:
        """The e-stop's urgent half: the active sweep told to end, then the PLC's e-stop; no store write.

        The sweep is told to end even when the PLC write fails (both links busy or down: the
        client then stops the heartbeat and the watchdog zeroes the outputs); before, the error
        skipped the abort, and the sweep recovered from the watchdog fault and went on."""
        # The sweep is told first (microseconds): a run that sees the e-stop's fault before the flag
        # would otherwise take it for a failed point, and the sweep would end `failed`, not `aborted`.
        sid = self.active_id
        if sid is not None:
            self._abort_reason = reason if reason.startswith("e-stop") else f"e-stop: {reason}"
            self._abort_at = time.monotonic()
            self._abort.set()
            self._resume.set()
        self.driver.estop()
        return sid

    def estop_published(self, sid: int | None) -> None:
        """The e-stop's event, once the caller has its answer. While an e-stop is latched (until
        ``estop_cleared``: a person's reset, or a start) a repeated one that ends no sweep is
        coalesced: counted in ``estops_coalesced``, not logged again (557 calls a second
        added a row each to the live log, and every dashboard refetched on each)."""
        with self._estop_latch_lock:
            if sid is None and self._estop_latched:
                self.estops_coalesced += 1
                return
            self._estop_latched = True
        self._publish("estop", {"sweep_id": sid})

    def estop_cleared(self) -> None:
        """The PLC's e-stop was reset: the next e-stop is published again."""
        with self._estop_latch_lock:
            self._estop_latched = False

    def join(self, timeout: float | None = None) -> None:
        t = self._thread
        if t is not None:
            t.join(timeout)

    def wait_ended(self, timeout: float) -> bool:
        """Wait until no sweep is active (its end stored); True if it ended within ``timeout``."""
        self.join(timeout)
        t = self._thread
        return t is None or not t.is_alive()

    # ------------------------------------------------------------ worker thread

    def _identity(self) -> dict:
        try:
            return self.driver.identity()
        except Exception as err:  # identity is informative; a sweep still records why it is missing
            return {"error": str(err)}

    def _nominal_point_s(self, f: float, periods: int) -> float:
        from rig.sweep.eta import nominal_point_s

        return nominal_point_s(f, periods, self.params.plc_period)

    def _publish(self, kind: str, data: dict) -> None:
        self.bus.publish(kind, data)

    def _set_sweep(self, sweep_id: int, state: str, reason: str | None = None) -> None:
        if state in TERMINAL_SWEEP_STATES:
            self.presence.disarm(sweep_id)  # before the end is seen: a reset after it must stay a reset
        self.store.set_sweep_state(sweep_id, state, reason)
        self._publish("sweep_state", {"sweep_id": sweep_id, "state": state, "reason": reason})

    def _end_sweep(self, sweep_id: int, state: str, reason: str) -> None:
        """Record the end of a sweep; if the store refuses, keep it in ``unrecorded`` so the API still tells."""
        try:
            self._set_sweep(sweep_id, state, reason)
        except Exception as err:  # noqa: BLE001 - the sweep has ended either way
            log.error("could not record that sweep %s is %s (%s): %s", sweep_id, state, reason, err)
            reason = f"{reason} (not recorded in the store: {err})"
            with self._lock:
                self.unrecorded[sweep_id] = (state, reason)
            self._publish("sweep_state", {"sweep_id": sweep_id, "state": state, "reason": reason, "recorded": False})

    def tick(self) -> None:
        """Proof of life from the sweep thread (its loop and its waits call it); other threads' calls
        do nothing."""
        if self.lease.is_holder():
            self.lease.stamp()
            hook = self.on_tick
            if hook is not None:
                hook()

    def _result(self, future: Future, timeout: float | None, what: str, abortable: bool = False,
                setting: str = "simulation_timeout_s", timeout_error: type[FutureTimeout] = FutureTimeout):
        """``future.result(timeout)``, showing life every 100 ms meanwhile; a timeout names ``what``
        and the ``[sweep]`` setting that bounds it. ``abortable``: an abort ends the wait (the model's
        start-up, before any point)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self.tick()
            if abortable and self._abort.is_set():
                raise _Abort(self._abort_reason)
            left = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
            try:
                return future.result(max(left, 0.0))
            except FutureTimeout:
                if deadline is not None and time.monotonic() >= deadline:
                    raise timeout_error(f"{what} gave no result within {timeout:g} s ([sweep] {setting})") from None

    def _step(self, what: str, fn: Callable, *args, **kwargs):
        """``fn(*args, **kwargs)`` in a thread of its own, the sweep thread waiting for it and
        showing life every 100 ms (``_result``); its exception is raised here as it is. Stamps count
        only from the sweep thread, so it is this bounded wait that keeps the lease, never the step:
        after ``step_timeout_s`` the wait ends with StepTimeout naming ``what`` (the sweep fails),
        and a step that never returns is left in its daemon thread, holding nothing of the lease."""
        future: Future = Future()

        def work() -> None:
            if not future.set_running_or_notify_cancel():
                return
            try:
                future.set_result(fn(*args, **kwargs))
            except BaseException as err:  # noqa: BLE001 - handed to the sweep thread, which decides
                future.set_exception(err)

        threading.Thread(target=work, name=f"sweep step: {what}", daemon=True).start()
        return self._result(future, self.settings.step_timeout_s, what, setting="step_timeout_s",
                            timeout_error=StepTimeout)

    def _checkpoint(self, sweep_id: int) -> None:
        """Point boundary: honour abort, block while paused."""
        self.tick()
        if self._abort.is_set():
            raise _Abort(self._abort_reason)
        if not self._resume.is_set():
            with self._lock:
                self._progress.paused = True
            self._set_sweep(sweep_id, "paused")
            while not self._resume.wait(0.1):
                self.tick()
            with self._lock:
                self._progress.paused = False
            if self._abort.is_set():
                raise _Abort(self._abort_reason)
            self._set_sweep(sweep_id, "running")

    def _main(self, sweep_id, request: SweepRequest, queue: "CommandQueue | TargetQueue") -> None:
        current = None  # the point being measured, for an unexpected error
        self.lease.hold()
        try:
            # The rig waits for the model, not the other way round: once the simulator
            # process is up, each point's model runs finish while the rig measures it.
            self._result(self.simulator.ready_future(), self.settings.simulation_timeout_s, "the model's process (start-up)",
                         abortable=True)
            self._set_sweep(sweep_id, "running")
            while (item := queue.next()) is not None:
                idx, f, c, pid = item.index, item.frequency_hz, item.command_pct, item.point_id
                self._checkpoint(sweep_id)
                current = pid
                with self._lock:
                    p = self._progress
                    p.point_index, p.frequency_hz, p.command_pct, p.run = idx, f, c, None
                try:
                    on_target = self._run_point(sweep_id, pid, idx, f, c, request.periods,
                                                functools.partial(queue.measured, item))
                    with self._lock:
                        p = self._progress
                        if on_target:
                            p.done += 1
                        else:
                            p.failed += 1
                        if queue.total > p.total:  # a target's corrected point was added
                            p.run_seconds_total += (queue.total - p.total) * self._nominal_point_s(f, request.periods)
                            p.total = queue.total
                except _Abort:
                    self._mark_unfinished(pid)
                    raise
                except StoreError as err:
                    # The store cannot keep what is measured (disk full, read-only, damaged):
                    # measuring on would hold data only in memory. Stop, whatever the policy.
                    self.driver.safe_stop(f"point {idx}: the store failed")
                    reason = f"the store failed, so the sweep stopped: {err}"
                    log.error("sweep %s point %s: %s", sweep_id, idx, reason)
                    try:
                        self.store.set_point_state(pid, "failed", reason)
                    except StoreError as err2:  # the same cause, most likely; the log keeps it
                        log.error("sweep %s: could not record the failure of point %s: %s", sweep_id, idx, err2)
                    self._publish("point_failed", {"sweep_id": sweep_id, "index": idx, "frequency_hz": f, "command_pct": c, "reason": reason})
                    with self._lock:
                        self._progress.failed += 1
                    self._end_sweep(sweep_id, "failed", f"point {idx} ({f:g} Hz, {c:g} %): {reason}")
                    return
                except RigError as err:
                    self.driver.safe_stop(f"point {idx} failed")
                    if self._abort.is_set():  # the run ended because of the abort itself
                        self._mark_unfinished(pid)
                        raise _Abort(self._abort_reason) from None
                    reason = f"{type(err).__name__}: {err}"
                    log.warning("sweep %s point %s (%g Hz, %g %%) failed: %s", sweep_id, idx, f, c, reason)
                    self.store.set_point_state(pid, "failed", reason)
                    queue.failed(item, reason)
                    with self._lock:
                        self._progress.failed += 1
                    self._publish("point_failed", {"sweep_id": sweep_id, "index": idx, "frequency_hz": f, "command_pct": c, "reason": reason})
                    if self.settings.on_point_failure == "stop":
                        self._set_sweep(sweep_id, "failed", f"point {idx} ({f:g} Hz, {c:g} %) failed: {reason}")
                        return
                    try:
                        cleared = self.driver.recover(self.settings.recover_timeout_s)
                        if cleared:
                            log.warning("sweep %s: the recovery after point %s cleared %s", sweep_id, idx, cleared)
                    except RigError as err2:
                        self._set_sweep(sweep_id, "failed", f"point {idx} failed ({reason}) and the rig did not recover: {err2}")
                        return
                else:
                    current = None
                finally:
                    with self._lock:
                        self._progress.run_seconds_done += self._nominal_point_s(f, request.periods)
            with self._lock:
                failed = self._progress.failed
            self._set_sweep(sweep_id, "done", f"{failed} point(s) failed" if failed else None)
        except _Abort as a:
            self.driver.safe_stop(a.reason)
            self._end_sweep(sweep_id, self._abort_state, a.reason)
        except BaseException as err:  # unexpected: outputs to 0 V, then record why
            self.driver.safe_stop("unexpected error")
            log.exception("sweep %s failed unexpectedly", sweep_id)
            if current is not None:  # the point was left 'running': say why it ended
                try:
                    self.store.set_point_state(current, "failed", f"unexpected error: {type(err).__name__}: {err}")
                except Exception:  # noqa: BLE001 - already failed or the store refuses; the sweep state still tells
                    log.exception("could not mark the point of sweep %s failed", sweep_id)
            self._end_sweep(sweep_id, "failed", f"unexpected error: {type(err).__name__}: {err}")
        finally:
            self.presence.disarm(sweep_id)
            self.lease.release()
            with self._lock:
                if self._progress is not None:
                    self._progress.point_index = None

    def _mark_unfinished(self, pid: int) -> None:
        """The point the abort cut short: ``failed`` for an abort or e-stop, ``incomplete`` when the
        service stopped (as ``mark_interrupted_on_startup`` marks it after a crash)."""
        state = "incomplete" if self._abort_state == "interrupted" else "failed"
        self.store.set_point_state(pid, state, f"not finished: {self._abort_reason}")

    def _run_point(self, sweep_id: int, pid: int, idx: int, f: float, c: float, periods: int,
                   decide: Callable[[dict], str | None] | None = None) -> bool:
        """Measure one point (single, then dual) beside its model run and store both. ``decide``
        gets the runs' measured harmonics ({valves: Harmonics}) once stored and may return why the point
        failed (a target sweep's point that missed its target); True if the point is done."""
        self.driver.check_ready()  # an e-stop or a fault since the last point: nothing moves
        table = command_table(f, c, self.params.plc_period)
        n = table.run_samples(periods)
        self.store.set_point_state(pid, "running")
        self._publish("point_started", {"sweep_id": sweep_id, "index": idx, "frequency_hz": f, "command_pct": c})
        sim = self.simulator.submit(table.counts, n, f, periods, params=self._sim_params)
        sim_done_at: list[float] = []
        sim.add_done_callback(lambda _f: sim_done_at.append(time.monotonic()))
        self.driver.prepare(table.counts)
        run_s = n * self.params.plc_period
        timeout = run_s * self.settings.run_timeout_factor + self.settings.run_timeout_margin_s
        harmonics = {}
        for valves in ("single", "dual"):
            if self._abort.is_set():
                raise _Abort(self._abort_reason)
            with self._lock:
                self._progress.run = valves
            self._publish("run_started", {"sweep_id": sweep_id, "index": idx, "valves": valves})
            run_id = self.driver.run(valves, n, timeout, self._abort)
            if self._abort.is_set():
                raise _Abort(self._abort_reason)
            arrival = self.inbox.wait_for(run_id, self.settings.export_timeout_s, self._abort, on_wait=self.tick)
            self._step(f"storing the {valves} run's record", self.store.add_run, pid, valves, arrival.record,
                       arrival.path.name, table.counts, periods=periods)
            run = SweepRun(arrival.path.name, f, c, valves, periods, arrival.record)
            harmonics[valves] = self._step(f"the {valves} run's harmonics", run_harmonics, run, self.params.plc_period)
            self._publish("run_done", {"sweep_id": sweep_id, "index": idx, "valves": valves, "run_id": run_id, "file": arrival.path.name})
        measured_at = time.monotonic()  # the dual run's record is in
        measured = self._step("the point's measured metrics", point_metrics, harmonics["single"], harmonics["dual"])
        simulated = self._result(sim, self.settings.simulation_timeout_s, "the model run of this point")
        # > 0: the model's result was there that long before the measurement ended.
        sim_lead_s = measured_at - (sim_done_at[0] if sim_done_at else time.monotonic())

        def store_metrics() -> None:
            self.store.set_metrics(pid, "measured", measured.summary(), measured.curves())
            self.store.set_metrics(pid, "simulated", simulated["summary"], simulated["curves"])

        self._step("storing the point's metrics", store_metrics)
        miss = self._step("the target's correction", decide, harmonics) if decide is not None else None
        if miss is not None:
            self.store.set_point_state(pid, "failed", miss)
            self._publish("point_failed", {"sweep_id": sweep_id, "index": idx, "frequency_hz": f, "command_pct": c,
                                           "reason": miss})
            return False
        self.store.set_point_state(pid, "done")
        self._publish(
            "point_done",
            {
                "sweep_id": sweep_id,
                "index": idx,
                "frequency_hz": f,
                "command_pct": c,
                "measured": measured.summary(),
                "simulated": simulated["summary"],
                "simulation_lead_s": round(sim_lead_s, 4),
                "progress": self.progress(sweep_id),
            },
        )
        return True
