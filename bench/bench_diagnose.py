"""``rig diagnose`` on 36-run sweeps (6 frequencies x 3 commands x 2 modes): target <= 30 s, median.

Two sweeps: practice_junction (tests/data, made by an independent
implementation of the spec; one cause) and a sweep measured on the emulated
rig with three hidden causes (valve_mismatch + friction + measurement_delay,
seeded), which exercises the whole search up to 3 causes. Timed: reading the
folder and the whole diagnosis, median of 3 repeats after one warm-up (numba's
on-disk cache loads in the warm-up). CPU seconds are printed beside the wall
time: on a shared machine the wall time is mostly waiting for a core.
``RIG_BENCH_REPEATS=1 python -m bench diagnose`` times one run after the warm-up (enough for the
CPU seconds and the model-run counts, which do not depend on the load).
"""

from __future__ import annotations

import os
import statistics
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from rig.diagnose.diagnosis import diagnose
from rig.diagnose.load import load_sweep
from rig.model import load_params

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "tests" / "data" / "practice_junction.tar.xz"
TARGET_S = 30.0
REPEATS = int(os.environ.get("RIG_BENCH_REPEATS", "3"))  # 1: one timed run after the warm-up (CPU seconds on a busy machine)
TRIPLE = ("valve_mismatch", "friction", "measurement_delay")


def _one(folder: Path, params):
    t0, c0 = time.perf_counter(), time.process_time()
    d = diagnose(load_sweep(folder), params)
    return time.perf_counter() - t0, time.process_time() - c0, d


def _bench(name: str, folder: Path, params) -> None:
    t_warm, _, _ = _one(folder, params)
    results = [_one(folder, params) for _ in range(REPEATS)]
    times = [t for t, _, _ in results]
    med = statistics.median(times)
    _, cpu, d = min(results, key=lambda r: abs(r[0] - med))
    t = d.timing
    print(f"  (load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, executor {t['executor']['kind']})")
    print(f"{name}: {len(d.runs)} runs; warm-up {t_warm:.1f} s; median {med:.1f} s of {REPEATS} "
          f"({', '.join(f'{x:.1f}' for x in times)}), CPU {cpu:.1f} s; target <= {TARGET_S:g} s: "
          f"{'OK' if med <= TARGET_S else 'TOO SLOW'}")
    print(f"  verdict {d.verdict}, causes {', '.join(c['cause'] for c in d.causes) or 'none'}; "
          f"{t['model_runs']} model runs in {t['batch_calls']} batch calls; stages: "
          + ", ".join(f"{k} {v:.1f} s" for k, v in t["stages_s"].items()))


def run() -> None:
    import numba

    sys.path.insert(0, str(ROOT))
    from tests.sweep_factory import draw_effects, emulator_sweep

    params = load_params(overrides={"output_conversion_time": 0.0})  # the practice sweeps: an ideal-hold rig
    print(f"{numba.get_num_threads()} numba threads, {os.cpu_count()} cores; load average at start "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ARCHIVE, "r:xz") as tf:
            tf.extractall(tmp, filter="data")
        _bench("practice_junction", Path(tmp) / "practice_junction", params)
        effects = draw_effects(TRIPLE, 11)
        folder = emulator_sweep(Path(tmp) / "triple", effects, 11)
        print("hidden: " + ", ".join(f"{k} = {v:.4g}" for k, v in effects.items()))
        _bench("three hidden causes", folder, params)
    print("load average at end " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
