"""The thread pools beneath the model kernel (rig/model/threads.py): the libraries' defaults
(OpenBLAS a thread per core, libgomp's idle workers spinning) against what ``rig.model`` sets
(one OpenBLAS thread, ``OMP_WAIT_POLICY=PASSIVE``).

Both libraries read their variables when they are loaded, so each setting runs in processes of
its own: the two alternate, ``REPEATS`` processes each, each timing one diagnosis of the 36-run
practice_junction sweep (tests/data, one cause) after a warm-up. Printed: the medians of wall and
CPU seconds (the process and all its threads) and their ratios quiet / default. The defaults are
forced by ``OMP_WAIT_POLICY=""`` (libgomp ignores an unknown value) and
``OPENBLAS_NUM_THREADS=<cores>``, values rig.model keeps because they are set.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "tests" / "data" / "practice_junction.tar.xz"
REPEATS = int(os.environ.get("RIG_BENCH_REPEATS", "3"))

CHILD = r"""
import json, sys, time
from rig.diagnose.diagnosis import diagnose
from rig.diagnose.load import load_sweep
from rig.model import load_params
params = load_params(sys.argv[2])
runs = load_sweep(sys.argv[1])
diagnose(runs, params)  # warm-up: numba's cache, the thread pool
t0, c0 = time.perf_counter(), time.process_time()
d = diagnose(runs, params)
print(json.dumps({"wall": time.perf_counter() - t0, "cpu": time.process_time() - c0, "cause": d.cause,
                  "runs": d.timing["model_runs"]}))
"""


SETTINGS = {
    "libraries' defaults": {"OMP_WAIT_POLICY": "", "OPENBLAS_NUM_THREADS": str(os.cpu_count() or 1)},
    "rig.model's (quiet)": {},
}


def _child(folder: Path, config: Path, setting: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OPENBLAS_NUM_THREADS")}
    env.update(SETTINGS[setting], PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", CHILD, str(folder), str(config)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def run() -> None:
    config = ROOT / "tests" / "data" / "ideal_hold.toml"
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ARCHIVE) as tar:
            tar.extractall(tmp, filter="data")
        folder = next(p.parent for p in Path(tmp).rglob("sweep.csv"))
        got: dict[str, list[dict]] = {name: [] for name in SETTINGS}
        for _ in range(REPEATS):
            for name in got:
                got[name].append(_child(folder, config, name))
    print(f"  (load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {REPEATS} processes each, alternating)")
    med = {}
    for name, rows in got.items():
        wall = statistics.median(r["wall"] for r in rows)
        cpu = statistics.median(r["cpu"] for r in rows)
        med[name] = (wall, cpu)
        causes = sorted({r["cause"] for r in rows})
        walls = ", ".join(f"{r['wall']:.2f}" for r in rows)
        print(f"  {name:22s} diagnosis median wall {wall:.2f} s, CPU {cpu:.2f} s "
              f"({walls}); cause {causes}, {rows[0]['runs']} model runs")
    (w0, c0), (w1, c1) = med["libraries' defaults"], med["rig.model's (quiet)"]
    print(f"ratio quiet / defaults: wall {w1 / w0:.2f}, CPU {c1 / c0:.2f}")
