"""The run executors: local numba batch vs a real distributed.LocalCluster (2 worker processes).

The cluster is started once for the module on 127.0.0.1; nothing is mocked. The runs are short
(50 and 20 Hz) and the blocks small, so a few seconds of model time make many tasks.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from rig.errors import RigError, SimulationError
from rig.model import Mode, RigParams, run_spec, simulate_batch
from rig.model.executor import DaskExecutor, LocalExecutor, make_executor, plan_blocks, plan_chunks

distributed = pytest.importorskip("distributed")

BLOCK_STEPS = 8_000  # 5 runs of 50 Hz per simulate_batch call: many small tasks
TINY_TASK_S = 1e-6  # one block per task


def _specs(n_points: int) -> list:
    base = RigParams()
    out = []
    for i in range(n_points):
        p = base.with_updates(tee_bore=2.2e-3 + 1.5e-3 * i / max(1, n_points - 1), mass=8.0 + (i % 5))
        for f in (50.0, 20.0) if i % 3 == 0 else (50.0,):
            out.extend(run_spec(p, f, 100.0, m) for m in (Mode.single, Mode.dual))
    return out


def _same(a, b) -> bool:
    return len(a) == len(b) and all(
        type(x) is type(y) and (str(x) == str(y) if isinstance(x, SimulationError) else
                                x.frequency_hz == y.frequency_hz and np.array_equal(x.coeffs, y.coeffs))
        for x, y in zip(a, b))


@pytest.fixture(scope="module")
def cluster():
    simulate_batch(_specs(1))  # compile here first: the workers then load numba's cache
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40) as lc:
        yield lc


@pytest.fixture(scope="module")
def dask_ex(cluster):
    with DaskExecutor(cluster.scheduler_address, target_task_s=TINY_TASK_S, block_steps=BLOCK_STEPS) as ex:
        yield ex


@pytest.fixture(scope="module")
def local_ex():
    return LocalExecutor(target_task_s=TINY_TASK_S, block_steps=BLOCK_STEPS)


def test_blocks_cover_the_runs_in_order_and_respect_the_budget():
    specs = _specs(12)
    blocks = plan_blocks(specs, 10, BLOCK_STEPS)
    assert blocks[0][0] == 0 and blocks[-1][1] == len(specs)
    assert all(a < b for a, b in blocks) and all(b == c for (_, b), (c, _) in zip(blocks, blocks[1:]))
    for a, b in blocks:
        steps = sum(s.n_samples * 10 for s in specs[a:b])
        assert steps <= BLOCK_STEPS or b - a == 1
    # chunks are whole blocks, and a budget of many blocks merges them
    chunks = plan_chunks(specs, 10, 1e9, BLOCK_STEPS)
    assert chunks == [blocks]
    assert [b for c in plan_chunks(specs, 10, 2 * BLOCK_STEPS, BLOCK_STEPS) for b in c] == blocks


def test_local_executor_matches_simulate_batch_to_rounding(local_ex):
    specs = _specs(6)
    got = local_ex.run(specs)
    ref = simulate_batch(specs)
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert np.allclose(g.coeffs, r.coeffs, rtol=1e-9, atol=1e-15)


def test_cluster_results_are_bit_for_bit_the_local_ones(dask_ex, local_ex):
    specs = _specs(16)
    seen = []
    got = dask_ex.run(specs, progress=lambda done, total: seen.append((done, total)))
    assert _same(got, local_ex.run(specs))
    assert len(seen) > 4 and seen[-1] == (len(specs), len(specs))  # many tasks, streamed


def test_failed_runs_come_back_in_place_or_raise_like_simulate_batch(dask_ex, local_ex):
    ok = run_spec(RigParams(), 50.0, 100.0, Mode.single)
    hits_end_stop = run_spec(RigParams(stroke=2e-4), 50.0, 100.0, Mode.single)
    specs = [ok, hits_end_stop, ok]
    with pytest.raises(SimulationError, match="end stop"):
        simulate_batch(specs)
    for ex in (dask_ex, local_ex):
        res = ex.run(specs, raise_errors=False)
        assert isinstance(res[1], SimulationError) and "end stop" in str(res[1])
        assert not isinstance(res[0], SimulationError) and not isinstance(res[2], SimulationError)
        with pytest.raises(SimulationError, match="end stop"):
            ex.run(specs)


def test_killing_a_worker_mid_study_completes_with_the_same_results(cluster, dask_ex, local_ex):
    specs = _specs(24)
    pids = dask_ex.client.run(os.getpid)
    killed = []
    out = [None] * len(specs)
    for start, chunk in dask_ex.as_completed(specs):
        out[start : start + len(chunk)] = chunk
        if not killed:  # the study has started and most tasks are still to come
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)
    assert killed and all(r is not None for r in out)
    assert _same(out, local_ex.run(specs))
    # the nanny brings a new worker process up
    deadline = time.monotonic() + 30
    while len(dask_ex.client.nthreads()) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert len(dask_ex.client.nthreads()) == 2
    assert killed[0] not in dask_ex.client.run(os.getpid).values()


def test_leaving_the_stream_early_leaves_no_task_on_the_cluster(dask_ex):
    stream = dask_ex.as_completed(_specs(24))
    next(stream)
    stream.close()  # what a break or Ctrl-C in the consumer does

    def busy(dask_scheduler):
        return len(dask_scheduler.tasks)

    deadline = time.monotonic() + 20
    while dask_ex.client.run_on_scheduler(busy) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert dask_ex.client.run_on_scheduler(busy) == 0
    assert not any(dask_ex.client.processing().values())


def test_unreachable_scheduler_is_a_one_line_error():
    t0 = time.monotonic()
    with pytest.raises(RigError, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:9") as err:
        DaskExecutor("tcp://127.0.0.1:9", connect_timeout_s=1.0)
    assert "\n" not in str(err.value)
    assert time.monotonic() - t0 < 30


def test_make_executor_uses_the_environment(monkeypatch, cluster):
    monkeypatch.delenv("RIG_DASK_SCHEDULER", raising=False)
    assert isinstance(make_executor(), LocalExecutor)
    monkeypatch.setenv("RIG_DASK_SCHEDULER", cluster.scheduler_address)
    with make_executor() as ex:
        assert isinstance(ex, DaskExecutor) and ex.cores == 2 and ex.seconds_per_step() > 0
