"""The model beside the measurement: simulate each point from the exact INT table sent.

Runs in a separate process (a pool of one by default), so a point's three
model runs are computed while the rig measures it and never compete with the
heartbeat thread for the GIL.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor

import numpy as np

from rig.errors import RigError
from rig.model.metrics import point_metrics
from rig.model.params import RigParams
from rig.model.simulate import Mode, RunSpec, simulate_batch

log = logging.getLogger(__name__)


def simulate_point_from_counts(params: RigParams, counts: np.ndarray, n_samples: int, frequency_hz: float, periods: int) -> dict:
    """single, dual and dual-ideal runs of the table that was sent; summaries and curves."""
    counts = np.asarray(counts, dtype=np.int16)
    specs = [RunSpec(params, counts, n_samples, frequency_hz, m, periods) for m in (Mode.single, Mode.dual, Mode.ideal)]
    hs, hd, hi = simulate_batch(specs)
    m = point_metrics(hs, hd)
    mi = point_metrics(hs, hi)
    return {
        "summary": m.summary(),
        "curves": m.curves(),
        "ideal": {"amp_dual_mm": mi.amp_dual_mm, "improvement": mi.improvement, "peak_bias_gain": mi.peak_bias_gain},
        "h1": {
            "single": [hs.amplitude(1) * 1e3, hs.phase_deg(1)],
            "dual": [hd.amplitude(1) * 1e3, hd.phase_deg(1)],
        },
    }


def _warm_up(params: RigParams) -> bool:
    from rig.model.table import command_table

    t = command_table(50, 20, params.plc_period)
    simulate_point_from_counts(params, t.counts, t.run_samples(5), 50.0, 5)
    return True


def _exit_with_parent(parent_pid: int, period_s: float = 0.5) -> None:
    """Pool initializer: the worker ends when the service that started it is gone.

    A killed service (SIGKILL, OOM) cannot shut its pool down, and the worker
    would otherwise live on as an orphan, one more per restart.

    Ctrl-C reaches every process of the terminal's group: the worker leaves SIGINT to the
    service, which stops it (before, each worker printed a KeyboardInterrupt traceback)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch():
        while True:
            time.sleep(period_s)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def close_pool(pool: ProcessPoolExecutor, timeout_s: float = 10.0) -> None:
    """Stop a process pool at once and completely: queued work cancelled, its workers ended (a
    point's model run is not waited for), their pipes and semaphores released, and the pool's
    manager thread joined. A pool left to its threads at the rig process's ``os._exit`` left the
    resource tracker warning of leaked semaphores at every stop.

    The manager thread is taken before the first ``shutdown``: ``shutdown(wait=False)`` forgets
    it, so a later ``shutdown(wait=True)`` joined nothing, and the thread dropped the last
    references to the call queue (running its semaphores' unlink) while the rig process was
    already at ``os._exit``: one semaphore unlinked but never unregistered, and the tracker's
    "leaked semaphore ... No such file" at one stop in eight."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    if manager is not None:
        # it joins the workers and the call queue's feeder thread, then ends; its own teardown
        # (the queues' finalizers) is done when join returns
        manager.join(timeout_s)
        if manager.is_alive():
            log.warning("a process pool's manager thread did not end within %g s", timeout_s)
    for proc in procs:
        proc.join(timeout_s)


class LiveSimulator:
    def __init__(self, params: RigParams, workers: int = 1):
        self.params = params
        # spawn: the service has threads (heartbeat, runner), and fork would copy their locks.
        self._pool: ProcessPoolExecutor | None = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_exit_with_parent, initargs=(os.getpid(),))
        self._ready = self._pool.submit(_warm_up, params)

    def submit(self, counts: np.ndarray, n_samples: int, frequency_hz: float, periods: int,
               params: RigParams | None = None) -> Future:
        """``params``: the model version the sweep runs (default: the baseline the simulator was made with)."""
        if self._pool is None:
            raise RigError("the live simulator is closed (the rig process is stopping)")
        return self._pool.submit(simulate_point_from_counts, params or self.params, np.asarray(counts), n_samples,
                                 frequency_hz, periods)

    def ready_future(self) -> Future:
        """Resolves once the worker process is up and warm."""
        return self._ready

    def wait_ready(self, timeout: float | None = None) -> bool:
        return self._ready.result(timeout)

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            close_pool(pool)  # and the last reference dropped: its queues' semaphores are unlinked now
