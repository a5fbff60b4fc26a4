"""Target-amplitude sweeps (issue 29): measured runs per target, baseline model beside an adopted one.

The plant is the model with a hidden effect; the planning model is either the baseline (it does
not know the effect) or the adopted one (the plant's own parameters: what a diagnosis that
recovered the effect exactly gives). Each target runs the service's loop (rig.model.target.plan,
then rig.model.target.correct with local_model's Jacobian) until the plant's harmonic-1
amplitude is within 1 %, at most 3 runs. The same loop on the emulated rig, with the adopted
version from a real diagnosis: tests/integration/test_model_loop.py prints its runs per target (1 each), and
tests/integration/test_target_sweep.py the baseline's (2 each).
"""

from __future__ import annotations

import time

from rig.model.params import RigParams
from rig.model.simulate import Mode, run_spec, simulate_batch
from rig.model.target import correct, end_stop_runs, local_model, plan

FREQUENCIES = (5.0, 20.0, 50.0)
AMPLITUDES_MM = (0.2, 0.4)
TOLERANCE = 0.01
MAX_RUNS = 3
HIDDEN = {
    "valve 2 at 80 %": {"valve2_gain_ratio": 0.8},
    "junction loss 0.4": {"junction_loss": 0.4},
    "oil at half its bulk modulus": {"bulk_modulus": 3.5e8},
    "supply 12 % low": {"supply_pressure": 5.3e6},
    "friction 150 N": {"coulomb_friction": 150.0},
    "valve 2 at 84 % + friction 150 N": {"valve2_gain_ratio": 0.84, "coulomb_friction": 150.0},
}


def _h1(p: RigParams, f: float, c: float) -> float:
    return simulate_batch([run_spec(p, f, c, Mode.dual)])[0].amplitude(1) * 1e3


def runs_to_target(model: RigParams, plant: RigParams, f: float, amp: float) -> tuple[int, float]:
    """(measured runs, last error in %) of one target; runs = MAX_RUNS + 1 if it missed."""
    command = plan(model, f, amp, "dual").command_pct
    previous = None
    for run in range(1, MAX_RUNS + 1):
        measured = _h1(plant, f, command)
        error = (measured - amp) / amp
        if abs(error) <= TOLERANCE:
            return run, error * 100
        predicted, slope = local_model(model, f, command, "dual")
        command, previous = correct(command, measured, amp, slope, predicted, previous), (command, measured)
    return MAX_RUNS + 1, error * 100


def run() -> None:
    base = RigParams()
    print(f"targets {', '.join(f'{a:g}' for a in AMPLITUDES_MM)} mm × {', '.join(f'{f:g}' for f in FREQUENCIES)} Hz, "
          f"dual, tolerance {TOLERANCE:.0%}, at most {MAX_RUNS} runs")
    print(f"{'hidden effect':36s} {'runs, baseline':>22s} {'runs, adopted':>22s}")
    t0 = time.perf_counter()
    for name, effect in HIDDEN.items():
        plant = base.with_updates(**effect)
        row = {}
        for label, model in (("baseline", base), ("adopted", plant)):
            runs = [runs_to_target(model, plant, f, a)[0] for f in FREQUENCIES for a in AMPLITUDES_MM]
            missed = sum(r > MAX_RUNS for r in runs)
            row[label] = f"max {max(min(r, MAX_RUNS) for r in runs)}, mean {sum(min(r, MAX_RUNS) for r in runs) / len(runs):.2f}" + (
                f", {missed} missed" if missed else "")
        print(f"{name:36s} {row['baseline']:>22s} {row['adopted']:>22s}")
    print(f"({time.perf_counter() - t0:.1f} s)")
    envelope_check_cost(base)


PAPER_GRID = [(f, c) for f in (5, 10, 15, 20, 25, 30, 35, 40, 45, 50) for c in (20, 40, 60, 80, 100)]


def envelope_check_cost(p: RigParams, repeats: int = 3) -> None:
    """What the start's envelope check (rig.sweep.targets.check_command_grid) costs on the paper grid:
    median of ``repeats`` wall times, with the 8-period check as the baseline of the ratio."""
    end_stop_runs(p, PAPER_GRID[:1], periods=8)  # compiled / cache loaded
    medians = {}
    for periods in (8, 50, 200):
        times, hits = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            hits = end_stop_runs(p, PAPER_GRID, periods=periods)
            times.append(time.perf_counter() - t)
        medians[periods] = sorted(times)[len(times) // 2]
        print(f"envelope check, paper grid, {periods:3d} periods: median {medians[periods]:.2f} s "
              f"({medians[periods] / medians[8]:.1f}x the 8-period check), {len(hits)} run(s) into the end stop")


if __name__ == "__main__":
    run()
