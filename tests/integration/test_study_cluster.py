"""Executor and studies on a real distributed.LocalCluster: 2 worker processes on 127.0.0.1.

The cluster is started once for the module; nothing is mocked. Runs are short (50 and 20 Hz)
and blocks small (BLOCK_STEPS), so a few seconds of model time make many tasks. Local and
cluster executors get the same block size, which is what makes them bit-for-bit equal.
"""

from __future__ import annotations

import os
import signal
import time

import distributed
import numpy as np
import pytest

from rig.errors import SimulationError
from rig.model import Mode, RigParams, run_spec, simulate_batch
from rig.model.executor import DaskExecutor, LocalExecutor, make_executor
from rig.study.envelope import envelope
from rig.study.runner import Progress
from rig.study.sensitivity import sensitivity
from rig.study.spec import parse_grid_axis, parse_range
from tests.unit.test_executor import BLOCK_STEPS, study_specs

TINY_TASK_S = 1e-6  # one block per task


def _same(a, b) -> bool:
    return len(a) == len(b) and all(
        type(x) is type(y) and (str(x) == str(y) if isinstance(x, SimulationError) else
                                x.frequency_hz == y.frequency_hz and np.array_equal(x.coeffs, y.coeffs))
        for x, y in zip(a, b))


@pytest.fixture(scope="module")
def cluster():
    simulate_batch(study_specs(1))  # compile here first: the workers then load numba's cache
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


ENVELOPE_AXES = ["tee_bore=2.5e-3:4e-3:4", "mass=5:20:3"]


def _envelope(ex, progress=False):
    return envelope(RigParams(), [parse_grid_axis(a) for a in ENVELOPE_AXES], [50.0], [20.0, 100.0], ex,
                    progress=progress)


def test_cluster_runs_are_bit_for_bit_the_local_ones_and_stream(dask_ex, local_ex):
    specs = study_specs(16)
    seen = []
    got = dask_ex.run(specs, progress=lambda done, total: seen.append((done, total)))
    assert _same(got, local_ex.run(specs))
    assert len(seen) > 4 and seen[-1] == (len(specs), len(specs))  # many tasks, streamed


def test_envelope_on_the_cluster_is_bit_for_bit_the_local_one(dask_ex, local_ex):
    on_cluster, local = _envelope(dask_ex), _envelope(local_ex)
    assert len(on_cluster.rows()) == 4 * 3 * 2 and on_cluster.failed == 0
    assert on_cluster.rows() == local.rows()  # every float equal, not close


def test_failed_runs_come_back_in_place_or_raise_on_the_cluster(dask_ex):
    ok = run_spec(RigParams(), 50.0, 100.0, Mode.single)
    hits_end_stop = run_spec(RigParams(stroke=1e-3), 50.0, 100.0, Mode.single)  # ±0.5 mm: the drift reaches it
    res = dask_ex.run([ok, hits_end_stop, ok], raise_errors=False)
    assert isinstance(res[1], SimulationError) and "end stop" in str(res[1])
    assert not isinstance(res[0], SimulationError) and not isinstance(res[2], SimulationError)
    with pytest.raises(SimulationError, match="end stop"):
        dask_ex.run([ok, hits_end_stop, ok])


def test_sobol_finds_the_dominant_and_the_ineffective_parameter(cluster):
    # sensor_gain scales single and dual displacement alike, so the gains cannot depend on it;
    # density over ±2 % barely matters; tee_bore (the sink-flow area) carries the variance.
    axes = [parse_range(a) for a in ("tee_bore=2.5e-3:4e-3", "sensor_gain=0.5:2", "density=880:920")]
    with DaskExecutor(cluster.scheduler_address) as ex:  # default task sizes: the study is 640 runs
        assert ex.task_cost.measured == 0  # the probe's estimate until a task returns
        res = sensitivity(RigParams(), axes, [(50.0, 100.0)], 64, ex, progress=False, resamples=200)
        # the chunks of later calls are sized from the tasks measured in this one
        assert ex.task_cost.measured > 0 and ex.task_cost.seconds_per_step() > 0
    assert res.n_sets == 64 * (3 + 2)
    for out in ("peak_bias_gain", "improvement"):
        idx = res.indices[(0, out)]
        tee, gain, rho = 0, 1, 2
        assert abs(idx["ST"][gain]) < 1e-9 and abs(idx["S1"][gain]) < 1e-9
        assert idx["ST"][rho] < 0.01
        assert abs(idx["S1"][tee] - 1) <= idx["S1_conf"][tee] and abs(idx["ST"][tee] - 1) <= idx["ST_conf"][tee]
        assert idx["S1"][tee] > 0.5 and idx["ST"][tee] > 0.5


def test_leaving_the_stream_early_leaves_no_task_on_the_cluster(dask_ex):
    stream = dask_ex.as_completed(study_specs(24))
    next(stream)
    stream.close()  # what a break, an error or Ctrl-C in the consumer does

    def tasks(dask_scheduler):
        return len(dask_scheduler.tasks)

    deadline = time.monotonic() + 20
    while dask_ex.client.run_on_scheduler(tasks) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert dask_ex.client.run_on_scheduler(tasks) == 0
    assert not any(dask_ex.client.processing().values())


def test_make_executor_connects_to_the_scheduler_in_the_environment(monkeypatch, cluster):
    monkeypatch.setenv("RIG_DASK_SCHEDULER", cluster.scheduler_address)
    with make_executor() as ex:
        assert isinstance(ex, DaskExecutor) and ex.cores == 2 and ex.seconds_per_step() > 0


class _KillAfterFirstChunk(Progress):
    """Progress that SIGKILLs one worker process when the first chunk is back."""

    def __init__(self, total, pids):
        super().__init__(total, "test", every_s=1e9)
        self.pids, self.killed = pids, []

    def __call__(self, done, total=None):
        if not self.killed and done < self.total:
            os.kill(self.pids[0], signal.SIGKILL)
            self.killed.append(self.pids[0])
        super().__call__(done, total)


def test_killing_a_worker_mid_study_completes_with_the_same_results(dask_ex, local_ex):
    # last in the module: it leaves the cluster with one worker while the nanny restarts the other
    pids = sorted(dask_ex.client.run(os.getpid).values())
    kill = _KillAfterFirstChunk(4 * 3 * 2 * 2, pids)
    on_cluster = _envelope(dask_ex, progress=kill)
    assert kill.killed and kill.count == kill.total
    assert on_cluster.failed == 0 and on_cluster.rows() == _envelope(local_ex).rows()
    assert kill.killed[0] not in dask_ex.client.run(os.getpid).values()
