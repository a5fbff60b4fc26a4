"""``close_pool`` ends a process pool completely before it returns (issue 24's quiet stop).

The rig process calls ``os._exit`` right after closing its pools. A pool thread still running
then (its manager thread, dropping the last references to the call queue and so unlinking its
semaphores) left one semaphore unlinked but not unregistered, and the resource tracker printed
"leaked semaphore objects ... No such file" at about one Ctrl-C stop of ``rig demo`` in eight.
"""

from __future__ import annotations

import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import util

from rig.sweep.simulator import _exit_with_parent, close_pool


def _slow(x: float) -> float:
    import time

    time.sleep(x)
    return x


def _semlock_finalizers() -> int:
    return sum(1 for f in list(util._finalizer_registry.values())
               if getattr(f, "_callback", None) is not None and "SemLock" in getattr(f._callback, "__qualname__", ""))


def test_close_pool_leaves_no_pool_thread_and_no_semaphore_behind():
    before_threads = set(threading.enumerate())
    before_locks = _semlock_finalizers()
    import os

    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_exit_with_parent, initargs=(os.getpid(),))
    assert pool.submit(_slow, 0.0).result(60) == 0.0
    pool.submit(_slow, 30.0)  # a model run in progress when the stop comes: not waited for
    procs = list(pool._processes.values())
    assert _semlock_finalizers() == before_locks + 5  # the call queue's 3, the result queue's 2
    close_pool(pool)
    left = [t for t in threading.enumerate() if t not in before_threads and t.is_alive()]
    assert left == [], left  # the manager thread (and the queue's feeder) ended, not still unwinding
    assert not any(p.is_alive() for p in procs)
    del pool
    import gc

    gc.collect()
    # every semaphore of the pool is unlinked and unregistered now, before any os._exit
    assert _semlock_finalizers() == before_locks
