"""The thread pools under the model: numba's kernel threads busy, the others quiet.

The model's parallel work is numba's kernel (``integrate_batch``, one run per thread). Two
thread pools of the libraries beneath it spun on the cores instead of sleeping, and took them
from that work, from the Python code between the batch calls, and from everything else on the
machine (on the rig, the rig process's heartbeat; in ``make test``, the other workers):

- **OpenBLAS** (numpy's and scipy's, one each): a thread per core, which spins after every BLAS
  call. The model's linear algebra is small (Levenberg-Marquardt on at most ten parameters,
  Jacobians of a few hundred rows), so a second BLAS thread never pays: one thread
  (``OPENBLAS_NUM_THREADS=1`` for processes started from here, threadpoolctl for the libraries
  already loaded).
- **OpenMP** (libgomp, numba's "omp" layer): a worker that has finished its share spins before it
  sleeps. ``OMP_WAIT_POLICY=PASSIVE``: it sleeps. libgomp reads the variable once, when numba loads
  it at the first parallel call, after this.

A value the user set for either variable is kept (and the loaded BLAS is then left alone).
``python -m bench threads`` measures the effect (docs/diagnosis.md §9).
"""

from __future__ import annotations

import os

BLAS_THREADS = 1
_done = False


def quiet_thread_pools() -> None:
    global _done
    if _done:
        return
    _done = True
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return  # the user's choice, also for the libraries loaded already
    os.environ["OPENBLAS_NUM_THREADS"] = str(BLAS_THREADS)  # children, and a BLAS loaded later
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=BLAS_THREADS, user_api="blas")  # the BLAS libraries loaded already (numpy's)


quiet_thread_pools()  # on import: rig.model imports this module before any other
