"""The harmonic fit's solver cache (rig/model/metrics.py, ``_solver``): a diagnosis with it
against the same diagnosis with it off (``SOLVER_CACHE_BYTES = 0``: every fit builds its design
and Gram matrices again, as before the cache).

One process, after a warm-up; the two settings alternate, ``REPEATS`` diagnoses each, of the
36-run practice_junction sweep (tests/data, one cause). Printed: medians of wall and CPU seconds,
their ratios cached / uncached, and the largest difference between the two diagnoses' fitted
values (the cache must change the arithmetic's order only, not the answer).
"""

from __future__ import annotations

import math
import os
import statistics
import tarfile
import tempfile
import time
from pathlib import Path

from rig.diagnose.diagnosis import diagnose
from rig.diagnose.load import load_sweep
from rig.model import load_params
from rig.model import metrics

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "tests" / "data" / "practice_junction.tar.xz"
REPEATS = int(os.environ.get("RIG_BENCH_REPEATS", "3"))


def _once(runs, params, budget: int):
    metrics.SOLVER_CACHE_BYTES = budget
    metrics._solvers.clear()
    metrics._solver_bytes = 0
    t0, c0 = time.perf_counter(), time.process_time()
    d = diagnose(runs, params)
    return time.perf_counter() - t0, time.process_time() - c0, d


def run() -> None:
    params = load_params(ROOT / "tests" / "data" / "ideal_hold.toml")
    budget = metrics.SOLVER_CACHE_BYTES
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ARCHIVE) as tar:
            tar.extractall(tmp, filter="data")
        runs = load_sweep(next(p.parent for p in Path(tmp).rglob("sweep.csv")))
    try:
        _once(runs, params, budget)  # warm-up: numba's cache, the thread pool
        got: dict[str, list] = {"uncached": [], "cached": []}
        for _ in range(REPEATS):
            got["uncached"].append(_once(runs, params, 0))
            got["cached"].append(_once(runs, params, budget))
    finally:
        metrics.SOLVER_CACHE_BYTES = budget
    print(f"  (load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {REPEATS} diagnoses each, alternating)")
    med = {}
    for name, rows in got.items():
        med[name] = (statistics.median(r[0] for r in rows), statistics.median(r[1] for r in rows))
        print(f"  {name:9s} diagnosis median wall {med[name][0]:.2f} s, CPU {med[name][1]:.2f} s "
              f"({', '.join(f'{r[0]:.2f}' for r in rows)}); cause {sorted({r[2].cause for r in rows})}, "
              f"{rows[0][2].timing['model_runs']} model runs")
    a, b = got["uncached"][0][2], got["cached"][0][2]
    pairs = [(x.get("value"), y.get("value")) for x, y in zip(a.candidates, b.candidates)]
    diff = max((abs(x - y) / max(abs(x), 1e-300) for x, y in pairs
                if isinstance(x, float) and isinstance(y, float) and math.isfinite(x) and math.isfinite(y)),
               default=0.0)
    same = [x["cause"] for x in a.candidates] == [y["cause"] for y in b.candidates]
    print(f"  the same candidates in the same order: {same}")
    print(f"  largest relative difference of a candidate's fitted value, cached vs uncached: {diff:.2g}")
    (w0, c0), (w1, c1) = med["uncached"], med["cached"]
    print(f"ratio cached / uncached: wall {w1 / w0:.2f}, CPU {c1 / c0:.2f}")
