"""``rig diagnose`` on a 36-run sweep (6 frequencies x 3 commands x 2 modes): target <= 20 s.

The sweep is practice_junction (tests/data, made by an independent
implementation of the spec). Timed: reading the folder and the whole
diagnosis, median of 3 repeats after one warm-up (numba's on-disk cache
loads in the warm-up). The time per candidate is its share of the batched
simulation wall time, by integration work; all candidates run in the same
parallel batches.
"""

from __future__ import annotations

import statistics
import tarfile
import tempfile
import time
from pathlib import Path

from rig.diagnose.diagnosis import diagnose
from rig.diagnose.load import load_sweep
from rig.model import load_params

ARCHIVE = Path(__file__).resolve().parents[1] / "tests" / "data" / "practice_junction.tar.xz"
TARGET_S = 20.0
REPEATS = 3


def _one(folder: Path, params):
    t0 = time.perf_counter()
    runs = load_sweep(folder)
    d = diagnose(runs, params)
    return time.perf_counter() - t0, d


def run() -> None:
    import numba

    params = load_params()
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ARCHIVE, "r:xz") as tf:
            tf.extractall(tmp, filter="data")
        folder = Path(tmp) / "practice_junction"
        t_warm, _ = _one(folder, params)
        results = [_one(folder, params) for _ in range(REPEATS)]
    times = [t for t, _ in results]
    med = statistics.median(times)
    t_med, d = min(results, key=lambda r: abs(r[0] - med))
    n_runs = len(d.runs)
    print(f"sweep: {n_runs} runs, {numba.get_num_threads()} numba threads; warm-up {t_warm:.2f} s")
    print(f"diagnose (read + fit all {len(d.candidates)} causes): median {med:.2f} s of {REPEATS} "
          f"({', '.join(f'{t:.2f}' for t in times)}), target <= {TARGET_S:g} s: {'OK' if med <= TARGET_S else 'TOO SLOW'}")
    t = d.timing
    print(f"  cause {d.cause}, {t['model_runs']} model runs in {t['batch_calls']} batch calls; "
          f"stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in t["stages_s"].items()))
    print(f"  {'candidate':<16}{'time [s]':>9}{'model runs':>12}")
    for c in d.candidates:
        print(f"  {c['cause']:<16}{t['per_candidate_s'][c['cause']]:>9.2f}{c['model_runs']:>12d}")
    print(f"  {'baseline':<16}{t['baseline_s']:>9.2f}{n_runs:>12d}")
