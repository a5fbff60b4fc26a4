"""The run executors without a cluster: blocks, the local executor against simulate_batch, errors.

The cluster side (a real distributed.LocalCluster) is tests/integration/test_study_cluster.py.
"""

from __future__ import annotations


import numpy as np
import pytest

from rig.errors import SimulationError
from rig.model import Mode, RigParams, run_spec, simulate_batch
from rig.model.executor import LocalExecutor, TaskCost, iter_chunks, plan_blocks, plan_chunks

BLOCK_STEPS = 8_000  # 5 runs of 50 Hz per simulate_batch call


def study_specs(n_points: int) -> list:
    """Single and dual runs of ``n_points`` parameter sets, mostly at 50 Hz, some at 20 Hz."""
    base = RigParams()
    out = []
    for i in range(n_points):
        p = base.with_updates(tee_bore=2.5e-3 + 1.5e-3 * i / max(1, n_points - 1), mass=8.0 + (i % 5))
        for f in (50.0, 20.0) if i % 3 == 0 else (50.0,):
            out.extend(run_spec(p, f, 100.0, m) for m in (Mode.single, Mode.dual))
    return out


def test_blocks_cover_the_runs_in_order_and_respect_the_budget():
    specs = study_specs(12)
    blocks = plan_blocks(specs, 10, BLOCK_STEPS)
    assert blocks[0][0] == 0 and blocks[-1][1] == len(specs)
    assert all(a < b for a, b in blocks) and all(b == c for (_, b), (c, _) in zip(blocks, blocks[1:]))
    for a, b in blocks:
        steps = sum(s.n_samples * 10 for s in specs[a:b])
        assert steps <= BLOCK_STEPS or b - a == 1
    assert len(blocks) > 4
    # chunks are whole blocks; a budget of many blocks merges them, a tiny one keeps them apart
    assert plan_chunks(specs, 10, 1e12, BLOCK_STEPS) == [blocks]
    assert plan_chunks(specs, 10, 1.0, BLOCK_STEPS) == [[b] for b in blocks]
    two = plan_chunks(specs, 10, 2 * BLOCK_STEPS, BLOCK_STEPS)
    assert [b for c in two for b in c] == blocks and len(blocks) / 2 <= len(two) < len(blocks)


def test_chunks_still_to_come_follow_a_changed_budget_and_keep_the_blocks():
    """The cluster re-sizes chunks from measured task times: a budget asked afresh per chunk."""
    specs = study_specs(12)
    blocks = plan_blocks(specs, 10, BLOCK_STEPS)
    budgets = iter([1.0, 1.0] + [1e12] * 10)  # two single-block chunks, then everything else in one
    chunks = list(iter_chunks(specs, 10, lambda: next(budgets), BLOCK_STEPS))
    assert chunks == [[blocks[0]], [blocks[1]], blocks[2:]]
    assert [b for c in chunks for b in c] == blocks  # the same simulate_batch calls: the same results


def test_task_cost_starts_at_the_probe_and_follows_the_median_of_finished_tasks():
    cost = TaskCost(2e-6, window=3)
    assert cost.seconds_per_step() == 2e-6
    cost.add(0.0, 100)  # a task that measured nothing teaches nothing
    cost.add(1.0, 0)
    assert cost.seconds_per_step() == 2e-6
    for seconds in (1.0, 1.2, 9.0):  # per 1e6 steps; one outlier does not move the median
        cost.add(seconds, 1_000_000)
    assert cost.seconds_per_step() == pytest.approx(1.2e-6)
    for seconds in (0.5, 0.5):  # only the last `window` tasks count: the machine got faster
        cost.add(seconds, 1_000_000)
    assert cost.seconds_per_step() == pytest.approx(0.5e-6)


def test_memory_bound_splits_blocks():
    specs = study_specs(4)
    budget = 3 * (max(s.n_samples for s in specs) * 10 + 1) * 8  # three of the longest runs
    blocks = plan_blocks(specs, 10, 1e12, max_bytes=budget)
    assert len(blocks) > 1 and blocks[-1][1] == len(specs)
    for a, b in blocks:  # the record simulate_batch allocates: longest run x runs x 8 bytes
        assert b - a == 1 or max(s.n_samples * 10 + 1 for s in specs[a:b]) * (b - a) * 8 <= budget


def test_local_executor_matches_simulate_batch_to_rounding():
    specs = study_specs(6)
    ex = LocalExecutor(target_task_s=1e-6, block_steps=BLOCK_STEPS)
    seen = []
    got = ex.run(specs, progress=lambda done, total: seen.append((done, total)))
    ref = simulate_batch(specs)
    assert len(got) == len(ref) and len(seen) > 2 and seen[-1] == (len(specs), len(specs))
    for g, r in zip(got, ref):
        assert g.frequency_hz == r.frequency_hz
        assert np.allclose(g.coeffs, r.coeffs, rtol=1e-9, atol=1e-15)


def test_local_failed_runs_come_back_in_place_or_raise_like_simulate_batch():
    ok = run_spec(RigParams(), 50.0, 100.0, Mode.single)
    hits_end_stop = run_spec(RigParams(stroke=1e-3), 50.0, 100.0, Mode.single)  # ±0.5 mm: the drift reaches it
    specs = [ok, hits_end_stop, ok]
    with pytest.raises(SimulationError, match="end stop"):
        simulate_batch(specs)
    ex = LocalExecutor()
    res = ex.run(specs, raise_errors=False)
    assert isinstance(res[1], SimulationError) and "end stop" in str(res[1])
    assert not isinstance(res[0], SimulationError) and not isinstance(res[2], SimulationError)
    with pytest.raises(SimulationError, match="end stop"):
        ex.run(specs)


def test_reduce_runs_per_group_and_never_splits_one():
    specs = study_specs(9)
    blocks = plan_blocks(specs, 10, 7_000, group=2)  # 7000 steps: not a whole number of pairs of 50 Hz runs
    assert all(a % 2 == 0 and b % 2 == 0 for a, b in blocks) and len(blocks) > 2
    ex = LocalExecutor(target_task_s=1e-6, block_steps=7_000)
    got = {}
    for start, chunk in ex.as_completed(specs, reduce=lambda pair: (pair[0].frequency_hz, len(pair)), group=2):
        got.update({start + j: v for j, v in enumerate(chunk)})
    assert got == {k: (specs[2 * k].frequency_hz, 2) for k in range(len(specs) // 2)}
    with pytest.raises(ValueError, match="whole groups"):
        plan_blocks(specs[:3], 10, group=2)
