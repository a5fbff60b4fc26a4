"""Executors for batches of model runs: the same call on the local cores or on a Dask cluster.

The whole API::

    from rig.model.executor import make_executor

    with make_executor(cluster=None) as ex:     # LocalExecutor; DaskExecutor when an address is
                                                # given or $RIG_DASK_SCHEDULER is set
        results = ex.run(specs, substeps=10, raise_errors=True, progress=None)
        for start, chunk in ex.as_completed(specs, substeps=10, raise_errors=True):
            ...                                  # chunk == results[start:start + len(chunk)]

- ``run`` takes and returns exactly what ``simulate_batch`` does (a list of ``RunSpec``; a
  list of ``Harmonics``, or with ``raise_errors=False`` a ``SimulationError`` in place of a
  failed run), so a caller switches with one line: ``simulate_batch(specs, ...)`` ->
  ``ex.run(specs, ...)``. The numbers equal ``simulate_batch``'s to rounding (a few ulp: the
  fits are solved per block, see below), and each executor's equal the other's exactly. With ``raise_errors=True`` it raises the first failed run in the
  order of ``specs``, as ``simulate_batch`` does. ``progress(done_runs, total_runs)`` is
  called after every chunk.
- ``as_completed`` streams the same results by chunk, in the order the chunks finish. Closing
  the generator early (``break``, an exception, Ctrl-C) cancels every chunk not yet started.
  ``as_completed(specs, reduce=fn, group=k)`` keeps every k consecutive runs in one block and
  returns ``fn(results of the k runs)`` per group instead, computed where the runs ran (a
  picklable module-level function): a study reduces its single/dual pairs on the workers, so
  the client does not become the bottleneck. The index is then the group's.
- Runs are cut into fixed blocks (``plan_blocks``: consecutive runs of at most ``block_steps`` =
  1e5 RK4 steps, about 0.5 s on one core), each one ``simulate_batch`` call. Blocks depend on the
  runs only, so every executor makes the same calls and the results are bit-for-bit equal
  (tests/integration/test_study_cluster.py checks local against a LocalCluster); BLAS rounds a least-squares fit
  of 5 runs differently from one of 64, so this is not automatic.
- Blocks are grouped into chunks (``iter_chunks``) whose cost, estimated as PLC samples x
  substeps x the seconds per RK4 step, is about ``target_task_s`` (default 1 s, within
  the 0.5-2 s that keeps scheduler overhead small and Ctrl-C prompt). Locally a chunk runs on all
  numba threads, costed by the probe; on a cluster it is one Dask task on one worker, costed by
  the probe until tasks finish and then by the median compute time per step of the executor's
  last finished tasks, over all its calls (``TaskCost``: the probe's short runs can misjudge a
  study's long ones by 2x, and a call's first chunks go out before any of them returns). A block of long
  (low-frequency) runs holds few of them, so on a many-core machine the local executor keeps
  fewer threads busy than one big ``simulate_batch`` call would; on 2-8 cores it does not matter.

Cluster workers must have this package installed (the same version; checked at connect) and
are best started with one thread each, one worker per core::

    dask scheduler --port 8786
    dask worker tcp://HOST:8786 --nworkers 8 --nthreads 1

At connect every worker runs a short probe that loads (or compiles) the numba kernels and times
one RK4 step; workers that join later warm up through a worker plugin. A worker with several
threads runs one chunk at a time on all of them (numba's default threading layer is not safe
for concurrent parallel calls).
"""

from __future__ import annotations

import os
import threading
import time
from contextlib import AbstractContextManager
from typing import Callable, Iterator, Protocol, Sequence

from rig.errors import RigError, SimulationError
from rig.model.metrics import Harmonics
from rig.model.simulate import DEFAULT_SUBSTEPS, Mode, RunSpec, run_spec, simulate_batch

RunResult = Harmonics | SimulationError
Progress = Callable[[int, int], None]
Reduce = Callable[[list], object]  # results of one group of runs -> one value, on the worker

SCHEDULER_ENV = "RIG_DASK_SCHEDULER"
TARGET_TASK_S = 1.0  # one chunk's estimated compute on one core
BLOCK_STEPS = 100_000  # RK4 steps of one simulate_batch call: ~0.5 s on one core
BATCH_BYTES = 200e6  # memory of one simulate_batch call's record (x at every substep)
CONNECT_TIMEOUT_S = 10.0


class Executor(Protocol):
    """What callers rely on; LocalExecutor and DaskExecutor implement it."""

    def run(self, specs: Sequence[RunSpec], substeps: int = DEFAULT_SUBSTEPS, raise_errors: bool = True,
            progress: Progress | None = None) -> list[RunResult]: ...

    def as_completed(self, specs: Sequence[RunSpec], substeps: int = DEFAULT_SUBSTEPS,
                     raise_errors: bool = True) -> Iterator[tuple[int, list[RunResult]]]: ...

    @property
    def cores(self) -> int: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- chunking


def run_steps(spec: RunSpec, substeps: int) -> int:
    """RK4 steps of one run: its cost unit."""
    return spec.n_samples * substeps


def plan_blocks(specs: Sequence[RunSpec], substeps: int, block_steps: float = BLOCK_STEPS,
                max_bytes: float = BATCH_BYTES, group: int = 1) -> list[tuple[int, int]]:
    """Contiguous [start, stop) ranges of ``specs``, each one ``simulate_batch`` call of at most
    ``block_steps`` RK4 steps (or one group) within ``max_bytes`` of record memory; blocks hold
    whole groups of ``group`` consecutive runs (len(specs) must be a multiple of it).

    The blocks depend on the runs only, never on the machine: a block's harmonic fits are one
    least-squares solve over its runs, and BLAS rounds differently for different column counts,
    so equal blocks are what makes every executor's results bit-for-bit equal.
    """
    if group < 1 or len(specs) % group:
        raise ValueError(f"{len(specs)} runs are not whole groups of {group}")
    out: list[tuple[int, int]] = []
    start, steps, longest = 0, 0, 0
    for i in range(0, len(specs), group):
        members = specs[i : i + group]
        cost = sum(run_steps(s, substeps) for s in members)
        rows = max(s.n_samples * substeps + 1 for s in members)
        too_slow = steps + cost > block_steps
        too_big = max(longest, rows) * 8 * (i + group - start) > max_bytes
        if i > start and (too_slow or too_big):
            out.append((start, i))
            start, steps, longest = i, 0, 0
        steps += cost
        longest = max(longest, rows)
    if start < len(specs):
        out.append((start, len(specs)))
    return out


def iter_chunks(specs: Sequence[RunSpec], substeps: int, steps_per_chunk: Callable[[], float],
                block_steps: float = BLOCK_STEPS, group: int = 1) -> Iterator[list[tuple[int, int]]]:
    """Whole consecutive blocks (``plan_blocks``) grouped into chunks of about ``steps_per_chunk()``
    RK4 steps, asked afresh for every chunk (so a measured cost can re-size the chunks still to
    come); a chunk is one task (at least one block). Chunks only group blocks: the results do not
    depend on them."""
    chunk: list[tuple[int, int]] = []
    steps, budget = 0.0, 0.0
    for a, b in plan_blocks(specs, substeps, block_steps, group=group):
        cost = sum(run_steps(s, substeps) for s in specs[a:b])
        if chunk and steps + cost <= budget:
            chunk.append((a, b))
            steps += cost
            continue
        if chunk:
            yield chunk
        chunk, steps, budget = [(a, b)], cost, steps_per_chunk()
    if chunk:
        yield chunk


def plan_chunks(specs: Sequence[RunSpec], substeps: int, steps_per_chunk: float,
                block_steps: float = BLOCK_STEPS, group: int = 1) -> list[list[tuple[int, int]]]:
    """``iter_chunks`` with a fixed budget of ``steps_per_chunk`` RK4 steps per chunk."""
    return list(iter_chunks(specs, substeps, lambda: steps_per_chunk, block_steps, group))


def _simulate_blocks(specs: Sequence[RunSpec], blocks: Sequence[tuple[int, int]], substeps: int,
                     reduce: Reduce | None = None, group: int = 1) -> list:
    """simulate_batch on each block of ``specs`` (offsets relative to ``specs``), concatenated;
    with ``reduce``, one ``reduce(results of a group)`` per group of ``group`` runs instead."""
    out: list = []
    for a, b in blocks:
        res = simulate_batch(specs[a:b], substeps, raise_errors=False)
        if reduce is None:
            out.extend(res)
        else:
            out.extend(reduce(res[k : k + group]) for k in range(0, len(res), group))
    return out


def _max_threads() -> int:
    """The number of threads numba was started with (NUMBA_NUM_THREADS)."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]  # set at numba import, not in its stubs


def _first_error(results: Sequence[RunResult]) -> SimulationError | None:
    return next((r for r in results if isinstance(r, SimulationError)), None)


# --------------------------------------------------------------------------- probe (runs on workers too)

_PROBE_RUNS = 4


def _probe_specs() -> list[RunSpec]:
    from rig.model.params import RigParams

    p = RigParams()
    return [run_spec(p, 50.0, 100.0, Mode.single if i % 2 else Mode.dual) for i in range(_PROBE_RUNS)]


def probe_seconds_per_step(threads: int = 1) -> dict:
    """Load the numba kernels (compiling them if the cache is cold), then time one batch on
    ``threads`` numba threads; returns seconds per RK4 step per core and this package's version."""
    import numba

    from rig import __version__

    specs = _probe_specs()
    old = numba.get_num_threads()
    used = max(1, min(threads, _max_threads()))
    numba.set_num_threads(used)
    try:
        simulate_batch(specs[:1])  # load / compile
        t0 = time.perf_counter()
        simulate_batch(specs)
        wall = time.perf_counter() - t0
    finally:
        numba.set_num_threads(old)
    steps = sum(run_steps(s, DEFAULT_SUBSTEPS) for s in specs)
    return {"seconds_per_step": wall * used / steps,
            "version": __version__, "pid": os.getpid()}


# --------------------------------------------------------------------------- local


class LocalExecutor(AbstractContextManager):
    """Today's numba batch on the local cores; chunks only bound memory and let results stream."""

    def __init__(self, target_task_s: float = TARGET_TASK_S, block_steps: float = BLOCK_STEPS):
        import numba

        self.target_task_s = target_task_s
        self.block_steps = block_steps
        self._threads = numba.get_num_threads()
        self._seconds_per_step: float | None = None

    @property
    def cores(self) -> int:
        return self._threads

    def seconds_per_step(self) -> float:
        """Measured cost of one RK4 step on one core (probed once per executor)."""
        if self._seconds_per_step is None:
            self._seconds_per_step = probe_seconds_per_step(1)["seconds_per_step"]
        return self._seconds_per_step

    def as_completed(self, specs: Sequence[RunSpec], substeps: int = DEFAULT_SUBSTEPS, raise_errors: bool = True,
                     reduce: Reduce | None = None, group: int = 1) -> Iterator[tuple[int, list]]:
        specs = list(specs)
        # All cores work on one chunk: its budget is target_task_s of wall time.
        budget = self.target_task_s * self._threads / self.seconds_per_step()
        for blocks in plan_chunks(specs, substeps, budget, self.block_steps, group):
            a, b = blocks[0][0], blocks[-1][1]
            chunk = _simulate_blocks(specs[a:b], [(x - a, y - a) for x, y in blocks], substeps, reduce, group)
            if raise_errors and reduce is None:
                err = _first_error(chunk)
                if err is not None:
                    raise err
            yield (a if reduce is None else a // group), chunk

    def run(self, specs: Sequence[RunSpec], substeps: int = DEFAULT_SUBSTEPS, raise_errors: bool = True,
            progress: Progress | None = None) -> list[RunResult]:
        return _collect(self.as_completed(specs, substeps, False), len(specs), raise_errors, progress)

    def close(self) -> None:
        pass

    def __exit__(self, *exc) -> None:
        self.close()


def _collect(stream, total: int, raise_errors: bool, progress: Progress | None) -> list[RunResult]:
    out: list[RunResult | None] = [None] * total
    done = 0
    for start, chunk in stream:
        out[start : start + len(chunk)] = chunk
        done += len(chunk)
        if progress is not None:
            progress(done, total)
    if raise_errors:
        err = _first_error(out)  # type: ignore[arg-type]
        if err is not None:
            raise err
    return out  # type: ignore[return-value]


# --------------------------------------------------------------------------- Dask

_WORKER_LOCK = threading.Lock()


def _run_chunk(specs: list[RunSpec], blocks: list[tuple[int, int]], substeps: int, reduce: Reduce | None = None,
               group: int = 1) -> tuple[list, float]:
    """One Dask task: one simulate_batch call on this worker's threads, one chunk at a time.

    Returns the results and the seconds they took to compute, which size the chunks still to come."""
    import numba

    try:
        from distributed import get_worker

        threads = get_worker().state.nthreads
    except (ImportError, ValueError, AttributeError):
        threads = 1
    with _WORKER_LOCK:
        old = numba.get_num_threads()
        numba.set_num_threads(max(1, min(threads, _max_threads())))
        try:
            t0 = time.perf_counter()
            out = _simulate_blocks(specs, blocks, substeps, reduce, group)
            return out, time.perf_counter() - t0  # compute only: the wait for the lock is not the chunk's cost
        finally:
            numba.set_num_threads(old)


def _warm_in_background() -> None:
    threading.Thread(target=lambda: _run_chunk(_probe_specs()[:1], [(0, 1)], DEFAULT_SUBSTEPS), daemon=True,
                     name="rig-numba-warm").start()


def _first_line(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    return text.splitlines()[0]


class TaskCost:
    """Wall seconds per RK4 step of one task on its worker: the probe's estimate until tasks finish,
    then the median of the last ``window`` finished tasks (the probe's short batch can be off by 2x
    for the long runs of a study, and the chunks should take ``target_task_s`` in fact)."""

    def __init__(self, initial_seconds_per_step: float, window: int = 16):
        self._initial = initial_seconds_per_step
        self._measured: list[float] = []
        self._window = window
        self._lock = threading.Lock()  # one executor may serve several streams at once

    def add(self, compute_s: float, steps: int) -> None:
        if steps > 0 and compute_s > 0:
            with self._lock:
                self._measured.append(compute_s / steps)
                del self._measured[:-self._window]

    @property
    def measured(self) -> int:
        """How many finished tasks the estimate rests on (0: still the probe's)."""
        with self._lock:
            return len(self._measured)

    def seconds_per_step(self) -> float:
        with self._lock:
            m = sorted(self._measured)
        return m[len(m) // 2] if m else self._initial


class DaskExecutor(AbstractContextManager):
    """Chunks of runs as Dask tasks on a distributed cluster; results stream back as they finish.

    ``address`` is a scheduler address (``tcp://HOST:8786``) or a ``distributed.Client``.
    At most ``in_flight`` x (worker threads) chunks are submitted at a time, so the client holds
    little and Ctrl-C has little to cancel.
    """

    def __init__(self, address, target_task_s: float = TARGET_TASK_S, block_steps: float = BLOCK_STEPS,
                 connect_timeout_s: float | None = None, in_flight: int = 3):
        try:
            from distributed import Client
        except ImportError:  # pragma: no cover - dask is a dependency
            raise RigError("--cluster needs dask and distributed: pip install 'ehes-rig[study]'") from None
        self.target_task_s = target_task_s
        self.block_steps = block_steps
        self.in_flight = in_flight
        connect_timeout_s = CONNECT_TIMEOUT_S if connect_timeout_s is None else connect_timeout_s
        if isinstance(address, Client):
            self.client, self._own_client, self.address = address, False, address.scheduler.address  # type: ignore[union-attr]
        else:
            self.address = str(address).strip()
            if not self.address:
                raise RigError("the Dask scheduler address is empty; expected tcp://HOST:8786")
            try:
                self.client = Client(self.address, timeout=connect_timeout_s, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as err:
                raise RigError(f"cannot reach the Dask scheduler at {self.address}: {_first_line(err)}") from None
            self._own_client = True
        try:
            self._register_warm_plugin()
            self._seconds_per_step = self._probe_workers(connect_timeout_s)
            self.task_cost = TaskCost(self._seconds_per_step / max(1, self._threads_per_worker()))
        except BaseException:
            self.close()
            raise

    # -- setup ---------------------------------------------------------------
    def _register_warm_plugin(self) -> None:
        from distributed.diagnostics.plugin import WorkerPlugin

        class RigWarmup(WorkerPlugin):
            name = "rig-numba-warmup"

            def setup(self, worker):  # runs on every worker, also ones that join later
                _warm_in_background()

        self.client.register_plugin(RigWarmup(), name=RigWarmup.name)

    def _probe_workers(self, timeout_s: float) -> float:
        """Warm and time every worker; check that they run this package's version."""
        from rig import __version__

        workers = self._wait_for_workers(timeout_s)
        futs = [self.client.submit(probe_seconds_per_step, 1, workers=[w], allow_other_workers=False, pure=False)
                for w in workers]
        try:
            infos = self.client.gather(futs)
        except Exception as err:
            raise RigError(f"Dask workers at {self.address} cannot run the model: {_first_line(err)} "
                           "(install this package on every worker)") from None
        bad = {i["version"] for i in infos} - {__version__}
        if bad:
            raise RigError(f"Dask workers at {self.address} run ehes-rig {', '.join(sorted(bad))}, "
                           f"this client {__version__}: install the same version everywhere")
        costs = sorted(i["seconds_per_step"] for i in infos)
        return costs[len(costs) // 2]

    def _wait_for_workers(self, timeout_s: float) -> list[str]:
        deadline = time.monotonic() + timeout_s
        while True:
            workers = list(self.client.nthreads())
            if workers:
                return workers
            if time.monotonic() > deadline:
                raise RigError(f"the Dask scheduler at {self.address} has no workers (waited {timeout_s:g} s)")
            time.sleep(0.1)

    # -- API -----------------------------------------------------------------
    @property
    def cores(self) -> int:
        return sum(self.client.nthreads().values())

    def _threads_per_worker(self) -> int:
        """A task runs on all of its worker's threads (one chunk at a time per worker): the median count."""
        counts = sorted(self.client.nthreads().values())
        return counts[len(counts) // 2] if counts else 1

    def seconds_per_step(self) -> float:
        return self._seconds_per_step

    def as_completed(self, specs: Sequence[RunSpec], substeps: int = DEFAULT_SUBSTEPS, raise_errors: bool = True,
                     reduce: Reduce | None = None, group: int = 1) -> Iterator[tuple[int, list]]:
        from distributed import as_completed as dask_as_completed

        specs = list(specs)
        calibration = self.task_cost  # kept across calls: a call's first chunks go out before any returns
        pending = iter_chunks(specs, substeps, lambda: self.target_task_s / calibration.seconds_per_step(),
                              self.block_steps, group)
        live: dict = {}  # future -> start
        queue = dask_as_completed(loop=self.client.loop)

        cores = {"n": max(1, self.cores), "at": time.monotonic()}

        def submit_more():
            if time.monotonic() - cores["at"] > 5.0:  # workers may come and go; ask now and then
                cores.update(n=max(1, self.cores), at=time.monotonic())
            limit = max(2, self.in_flight * cores["n"])
            while len(live) < limit:
                nxt = next(pending, None)
                if nxt is None:
                    return
                a, b = nxt[0][0], nxt[-1][1]
                blocks = [(x - a, y - a) for x, y in nxt]
                fut = self.client.submit(_run_chunk, specs[a:b], blocks, substeps, reduce, group, pure=False)
                live[fut] = (a, b)
                queue.add(fut)

        try:
            submit_more()
            for fut in queue:
                start, stop = live.pop(fut)
                try:
                    chunk, compute_s = fut.result()
                except SimulationError:
                    raise
                except Exception as err:
                    raise RigError(f"the Dask task of runs {start}..{stop - 1} failed on the cluster: "
                                   f"{_first_line(err)}") from None
                fut.release()
                calibration.add(compute_s, sum(run_steps(sp, substeps) for sp in specs[start:stop]))
                submit_more()
                if raise_errors and reduce is None:
                    bad = _first_error(chunk)
                    if bad is not None:
                        raise bad
                yield (start if reduce is None else start // group), chunk
        finally:
            if live:  # interrupted or failed: nothing of ours stays queued or running
                self.client.cancel(list(live), force=True)
                live.clear()

    def run(self, specs: Sequence[RunSpec], substeps: int = DEFAULT_SUBSTEPS, raise_errors: bool = True,
            progress: Progress | None = None) -> list[RunResult]:
        return _collect(self.as_completed(specs, substeps, False), len(specs), raise_errors, progress)

    def close(self) -> None:
        if getattr(self, "_own_client", False):
            self.client.close()
            self._own_client = False

    def __exit__(self, *exc) -> None:
        self.close()


def make_executor(cluster: str | None = None, **kwargs) -> LocalExecutor | DaskExecutor:
    """DaskExecutor on ``cluster`` (else $RIG_DASK_SCHEDULER) when one is named, else LocalExecutor."""
    address = cluster if cluster else os.environ.get(SCHEDULER_ENV, "").strip()
    if address:
        return DaskExecutor(address, **kwargs)
    return LocalExecutor(**{k: v for k, v in kwargs.items() if k in ("target_task_s", "block_steps")})


__all__ = ["Executor", "LocalExecutor", "DaskExecutor", "RunResult", "TaskCost", "make_executor", "plan_blocks",
           "plan_chunks", "iter_chunks",
           "probe_seconds_per_step", "SCHEDULER_ENV"]
