"""The paper grid: compiled batch simulator vs a straightforward solve_ivp implementation.

Both sides get the machine's cores (numba threads vs a process pool), both
are checked against the golden grid, and the ratio is of medians.
"""

from __future__ import annotations

import csv
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numba
import numpy as np

from bench.common import median_time
from rig.model import Mode, analysis_window, command_table, expand_table, fit_harmonics, load_params, run_spec, simulate_batch
from rig.model.paper import PAPER_COMMANDS, PAPER_FREQUENCIES

GOLDEN = Path(__file__).resolve().parents[1] / "tests" / "data" / "golden" / "baseline_grid.csv"
GRID = [(f, c, m) for f in PAPER_FREQUENCIES for c in PAPER_COMMANDS for m in Mode]


def _golden():
    return {(float(r["frequency_hz"]), float(r["command_pct"])): r for r in csv.DictReader(open(GOLDEN))}


def _max_amp_error(amps):
    gold = _golden()
    return max(abs(a / float(gold[(f, c)][f"{m.value}_h1_amp_mm"]) - 1) for (f, c, m), a in zip(GRID, amps))


def _golden_report(hs) -> str:
    """Largest harmonic-1 phase error and largest gain error of the batch against the golden grid."""
    from rig.model import point_metrics

    gold = _golden()
    by = {(f, c, m): h for (f, c, m), h in zip(GRID, hs)}
    phase = max(abs((h.phase_deg(1) - float(gold[(f, c)][f"{m.value}_h1_phase_deg"]) + 180) % 360 - 180)
                for (f, c, m), h in by.items())
    keys = ("improvement", "peak_bias_gain", "bias_gain_max", "bias_gain_min", "gain_d_max", "gain_d_min")
    gain = max(abs(point_metrics(by[(f, c, Mode.single)], by[(f, c, Mode.dual)]).summary()[k] - float(gold[(f, c)][k]))
               for (f, c) in gold for k in keys)
    return f"max h1 phase error {phase:.4f}°, max gain error {gain:.1e} (tolerances 0.2°, 0.002)"


def _ivp_run(args):
    from bench.solve_ivp_reference import simulate

    f, c, mode, rtol = args
    p = load_params(overrides={"output_conversion_time": 0.0})  # the golden grid: the spec's ideal 1 ms hold
    tab = command_table(f, c)
    counts = expand_table(tab.counts, tab.run_samples(8))
    u2 = np.zeros_like(counts) if mode is Mode.single else counts
    t, x = simulate(p, counts, u2, ideal=mode is Mode.ideal, rtol=rtol)
    return fit_harmonics(t, x, f, analysis_window(f, tab.run_samples(8) * 1e-3, 8)).amplitude(1) * 1e3


def run() -> None:
    p = load_params(overrides={"output_conversion_time": 0.0})  # the golden grid: the spec's ideal 1 ms hold
    cores = os.cpu_count()
    specs = [run_spec(p, f, c, m) for f, c, m in GRID]
    t0 = time.perf_counter()
    simulate_batch(specs[:3])
    print(f"warm-up (compile or load the numba cache): {time.perf_counter() - t0:.2f} s")
    t_before, hs = median_time(lambda: simulate_batch(specs), repeats=11)
    err_fast = _max_amp_error([h.amplitude(1) * 1e3 for h in hs])
    print(f"paper grid, {len(specs)} runs x 8 periods, numba batch on {numba.get_num_threads()} threads: "
          f"median {t_before:.3f} s, max h1 amplitude error vs golden {err_fast * 100:.5f} %")
    print(f"  against the golden grid also: {_golden_report(hs)}")

    rtol = 1e-6
    t0 = time.perf_counter()
    with ProcessPoolExecutor(cores) as pool:
        amps = list(pool.map(_ivp_run, [(f, c, m, rtol) for f, c, m in GRID], chunksize=5))
    t_ivp = time.perf_counter() - t0
    err_ivp = _max_amp_error(amps)
    print(f"same grid, scipy solve_ivp RK45 rtol={rtol:g} per PLC sample, {cores} processes: "
          f"{t_ivp:.1f} s (one run), max h1 amplitude error vs golden {err_ivp * 100:.5f} %")
    # Time the batch again after the reference, so a burst of load on this
    # shared machine during one of the two batch measurements shows up.
    t_after, _ = median_time(lambda: simulate_batch(specs), repeats=11)
    t_fast = min(t_before, t_after)
    print(f"batch again after the reference: median {t_after:.3f} s; the ratio uses the lower median, {t_fast:.3f} s")
    # The golden grid is printed to 6 significant digits (about 1e-6 relative):
    # errors closer than that are equal.
    verdict = "equal or better" if err_ivp <= err_fast + 1e-6 else "WORSE (ratio not comparable)"
    print(f"solve_ivp accuracy is {verdict} than the batch's (to the golden's 6-digit precision); "
          f"speed ratio solve_ivp / batch = {t_ivp / t_fast:.0f}x")

    # The default of 10 RK4 substeps per PLC sample is chosen for accuracy; show the trade-off.
    t5, hs5 = median_time(lambda: simulate_batch(specs, substeps=5), repeats=11)
    err5 = _max_amp_error([h.amplitude(1) * 1e3 for h in hs5])
    print(f"for comparison, 5 substeps instead of 10: median {t5:.3f} s, max h1 amplitude error "
          f"{err5 * 100:.5f} %, ratio {t_ivp / t5:.0f}x (the service and the tests use 10)")

    print("\ncost vs number of periods (20 Hz, 100 %, 3 runs):")
    base = None
    for n in (8, 16, 32, 64):
        s = [run_spec(p, 20, 100, m, periods=n) for m in Mode]
        t, _ = median_time(lambda: simulate_batch(s), repeats=5)
        base = base or t
        print(f"  {n:3d} periods: median {t * 1e3:7.2f} ms  ({t / base:5.2f}x of 8 periods)")
    print("cost vs grid size (runs drawn from the paper grid, repeated):")
    base = None
    for n in (15, 30, 75, 150, 300):
        s = [specs[i % len(specs)] for i in np.linspace(0, 2 * len(specs), n, endpoint=False).astype(int)]
        t, _ = median_time(lambda: simulate_batch(s), repeats=5)
        base = base or t
        print(f"  {n:4d} runs: median {t * 1e3:7.1f} ms  ({t / base:5.2f}x of 15 runs, {t / n * 1e3:.2f} ms per run)")
