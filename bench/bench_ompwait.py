"""OpenMP's wait policy for numba's parallel kernels: libgomp's default (an idle worker spins)
against PASSIVE (it sleeps), which ``rig.model`` sets unless the user set OMP_WAIT_POLICY.

libgomp reads the variable once, when it is loaded, so each policy runs in processes of its
own: the two alternate, ``REPEATS`` diagnoses each (the 36-run practice_junction sweep of
tests/data, one cause), after a warm-up in the same process. Printed: the medians of wall and
CPU seconds (this process and its threads) and their ratios PASSIVE / default.
``OMP_WAIT_POLICY=""`` is libgomp's default (an unknown value is ignored) and is not replaced by
rig.model's setdefault.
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


def _child(folder: Path, config: Path, policy: str) -> dict:
    env = {**os.environ, "OMP_WAIT_POLICY": policy, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", CHILD, str(folder), str(config)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def run() -> None:
    config = ROOT / "tests" / "data" / "ideal_hold.toml"
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(ARCHIVE) as tar:
            tar.extractall(tmp, filter="data")
        folder = next(p.parent for p in Path(tmp).rglob("sweep.csv"))
        got: dict[str, list[dict]] = {"": [], "PASSIVE": []}
        for _ in range(REPEATS):
            for policy in got:
                got[policy].append(_child(folder, config, policy))
    print(f"  (load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {REPEATS} processes each, alternating)")
    med = {}
    for policy, rows in got.items():
        wall = statistics.median(r["wall"] for r in rows)
        cpu = statistics.median(r["cpu"] for r in rows)
        med[policy] = (wall, cpu)
        causes = sorted({r["cause"] for r in rows})
        walls = ", ".join(f"{r['wall']:.2f}" for r in rows)
        print(f"  OMP_WAIT_POLICY={policy or '(libgomp default)':18s} diagnosis median wall {wall:.2f} s, CPU {cpu:.2f} s "
              f"({walls}); cause {causes}, {rows[0]['runs']} model runs")
    (w0, c0), (w1, c1) = med[""], med["PASSIVE"]
    print(f"ratio PASSIVE / default: wall {w1 / w0:.2f}, CPU {c1 / c0:.2f}")
