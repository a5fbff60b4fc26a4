"""Studies at scale: the local executor vs a LocalCluster side by side at 10^4 runs, and the costs
that project a 10^7-run Sobol study onto 100 workers (docs/studies.md).

Both sides get the machine's cores: numba threads locally, one single-threaded worker process per
core on the cluster. The runs are 50 Hz / 100 % (the shortest of the paper's grid, so the cluster's
per-task overhead weighs the most) with tee_bore and mass varied.
"""

from __future__ import annotations

import os
import pickle
import time

import numba
import numpy as np

N_RUNS = 10_000
SLICES = 4


def _specs(n_runs: int):
    from rig.model import RigParams
    from rig.study.spec import PointSpecs, params_at

    base = RigParams()
    specs_of = PointSpecs([(50.0, 100.0)], 8)
    n_sets = n_runs // 2
    out = []
    for i in range(n_sets):
        p = params_at(base, {"tee_bore": 2.2e-3 + 1.8e-3 * i / n_sets, "mass": 5.0 + 15.0 * ((i * 7919) % n_sets) / n_sets})
        out.extend(specs_of(p))
    return out


def _client_costs(specs) -> dict:
    """What the study client does per run, serially: build the spec, pickle it, reduce the pair."""
    from rig.model import RigParams, simulate_batch
    from rig.model.metrics import point_metrics
    from rig.study.spec import PointSpecs, params_at

    n = 2000
    t0 = time.perf_counter()
    base, specs_of = RigParams(), PointSpecs([(20.0, 100.0)], 8)
    for i in range(n // 2):
        specs_of(params_at(base, {"tee_bore": 2.2e-3 + 1e-6 * i}))
    build = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    blob = pickle.dumps(specs[:n], protocol=5)
    dump = (time.perf_counter() - t0) / n
    hs = simulate_batch(specs[:200])
    t0 = time.perf_counter()
    for k in range(0, 200, 2):
        point_metrics(hs[k], hs[k + 1])
    metrics = (time.perf_counter() - t0) / 200
    return {"build_s": build, "pickle_s": dump, "bytes": len(blob) / n, "metrics_s": metrics}


def run() -> None:
    import distributed
    from distributed import get_task_stream

    from rig.model.executor import DaskExecutor, LocalExecutor

    cores = numba.get_num_threads()
    specs = _specs(N_RUNS)
    steps = sum(s.n_samples * 10 for s in specs) / len(specs)
    print(f"{len(specs)} runs of {steps:.0f} RK4 steps (50 Hz / 100 %, 8 periods, 10 substeps) on {cores} cores "
          f"(load average {os.getloadavg()[0]:.1f})")

    # Local and cluster alternate over SLICES slices of the runs, so a change in the machine's load
    # (it is shared) falls on both sides alike; each side's time is the sum over its slices.
    local = LocalExecutor()
    local.seconds_per_step()
    local.run(specs[:50])  # warm
    bounds = np.linspace(0, len(specs), SLICES + 1).astype(int)
    ref, got, compute = [], [], []
    t_local = t_cluster = 0.0
    with distributed.LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=40) as lc:
        with DaskExecutor(lc.scheduler_address) as ex:
            ex.run(specs[:50])  # warm
            for a, b in zip(bounds, bounds[1:]):
                t0 = time.perf_counter()
                ref += local.run(specs[a:b])
                t_local += time.perf_counter() - t0
                with get_task_stream(ex.client) as ts:
                    t0 = time.perf_counter()
                    got += ex.run(specs[a:b])
                    t_cluster += time.perf_counter() - t0
                tasks = [t for t in ts.data if str(t.get("key", "")).startswith("_run_chunk")]
                compute += [sum(s["stop"] - s["start"] for s in t["startstops"] if s["action"] == "compute")
                            for t in tasks]
            sps = ex.seconds_per_step()

    same = all(np.array_equal(a.coeffs, b.coeffs) for a, b in zip(ref, got))
    r_local = len(specs) / t_local / cores
    r_cluster = len(specs) / t_cluster / cores
    overhead = 1 - r_cluster / r_local
    n_tasks = len(compute)
    mean_task = float(np.mean(compute)) if compute else float("nan")
    per_task_overhead = (t_cluster * cores - sum(compute)) / max(1, n_tasks)
    print(f"{'executor':10s} {'wall [s]':>9s} {'runs/s/core':>12s}")
    print(f"{'local':10s} {t_local:9.2f} {r_local:12.1f}")
    print(f"{'cluster':10s} {t_cluster:9.2f} {r_cluster:12.1f}")
    print(f"cluster overhead {overhead * 100:.1f} % (target <= 20 %); results bit-for-bit equal: {same}")
    print(f"{n_tasks} tasks, mean compute {mean_task:.3f} s (target 0.5-2 s), "
          f"idle/overhead per task {per_task_overhead * 1e3:.1f} ms; probe: {sps * 1e6:.2f} us per RK4 step per core")
    c = _client_costs(specs)
    print(f"client per run: build spec {c['build_s'] * 1e6:.0f} us, pickle {c['pickle_s'] * 1e6:.0f} us "
          f"({c['bytes']:.0f} B), reduce pair {c['metrics_s'] * 1e6:.0f} us")
    # projection: 10^7 runs of 20 Hz (4000 steps) on 100 single-thread workers; the study reduces
    # each single/dual pair on the worker (rig.study.runner.pair_metrics), so that cost is theirs
    runs, workers, steps20 = 1e7, 100, 4000
    run_s = steps20 * sps + c["metrics_s"] / 2
    compute_s = runs * run_s / workers
    tasks_n = runs * run_s / max(mean_task, 1e-9)
    client_s = runs * (c["build_s"] + c["pickle_s"])
    print(f"projection, 10^7 runs at 20 Hz on {workers} workers: compute incl. metrics {compute_s / 60:.1f} min, "
          f"{tasks_n:.0f} tasks (scheduler at ~1 ms/task: {tasks_n * 1e-3 / 60:.1f} min, in parallel), "
          f"client serial work {client_s / 60:.1f} min, data sent {runs * c['bytes'] / 1e9:.1f} GB")
