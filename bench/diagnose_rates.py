"""Hit rates and interval coverage of the diagnosis over seeded hidden-effect sweeps.

``python -m bench.diagnose_rates [--seeds 1 2 3] [--grid small|paper] [--chain-bias] [--cases NAME ...] [--out FILE]``

Every case of tests/diagnose_cases.py (each single cause, the pairs, the
triples, an effect outside the catalogue, a bad run, 3 % noise) is measured
on the emulated rig for each seed and diagnosed; a line per case and seed
says whether the result is right (tests/diagnose_cases.check) and, for every
hidden parameter, whether its 95 % interval holds the truth. With
``--chain-bias`` each sweep also carries a systematic chain error drawn up to
3x the chain's constants (amplitude +-0.45 %, timing +-20 us ~ 0.15 deg at
20 Hz), which the diagnosis is not told. The summary gives the hit rate and
the coverage; results are appended as JSON lines to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.diagnose.diagnosis import diagnose  # noqa: E402
from rig.diagnose.load import load_sweep  # noqa: E402
from rig.model import load_params  # noqa: E402
from tests import diagnose_cases as dc  # noqa: E402
from tests import sweep_factory as sf  # noqa: E402


def _with_chain_bias(seed: int):
    rng = np.random.default_rng([seed, 99])
    gain = 1.0 + rng.uniform(-0.0045, 0.0045)
    delay = rng.uniform(-20e-6, 20e-6)
    original = sf.emulator_sweep

    def biased(folder, effects, s, points=None, periods=8, timeout_s=60.0, record_hook=None):
        def hook(i, point, rec):
            if record_hook is not None:
                rec = record_hook(i, point, rec)
            return dataclasses.replace(rec, values=rec.values * gain, trigger_delay_s=rec.trigger_delay_s + delay)

        return original(folder, effects, s, points=points, periods=periods, timeout_s=timeout_s, record_hook=hook)

    return biased, {"gain": gain, "delay_s": delay}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.diagnose_rates")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--grid", choices=("small", "paper"), default="small")
    ap.add_argument("--chain-bias", action="store_true")
    ap.add_argument("--cases", nargs="*", default=None)
    ap.add_argument("--out", default="diagnose_rates.jsonl")
    a = ap.parse_args(argv)
    params = load_params()
    cases = [c for c in dc.all_cases() if not a.cases or c.name in a.cases]
    points = sf.grid(**dc.SMALL_GRID) if a.grid == "small" else sf.grid()
    hits = total = covered = intervals = 0
    misses = []
    with open(a.out, "a", encoding="utf-8") as out:
        for seed in a.seeds:
            for case in cases:
                bias = None
                if a.chain_bias:
                    dc.emulator_sweep, bias = _with_chain_bias(seed * 1000 + len(case.name))
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    folder, effects = dc.make_case_sweep(case, Path(tmp) / "sweep", seed, points=points)
                    t1 = time.perf_counter()
                    d = diagnose(load_sweep(folder), params).to_dict()
                    t2 = time.perf_counter()
                dc.emulator_sweep = sf.emulator_sweep
                problems = dc.check(case, d, effects)
                cov = []
                for c in d["causes"]:
                    for fld, (lo, hi) in c["interval"].items():
                        if fld in effects:
                            cov.append(bool(lo is not None and hi is not None and lo <= effects[fld] <= hi))
                total += 1
                hits += not problems
                intervals += len(cov)
                covered += sum(cov)
                if problems:
                    misses.append(f"{case.name} seed {seed}: {problems}")
                row = {"case": case.name, "seed": seed, "grid": a.grid, "chain_bias": bias, "effects": effects,
                       "verdict": d["verdict"], "causes": [c["cause"] for c in d["causes"]],
                       "ambiguous": [[c["cause"] for c in x["causes"]] for x in d["ambiguous"]],
                       "outliers": [o["file"] for o in d["outliers"]], "ok": not problems, "problems": problems,
                       "covered": cov, "sweep_s": t1 - t0, "diagnose_s": t2 - t1}
                out.write(json.dumps(row) + "\n")
                out.flush()
                print(f"{case.name:55s} seed {seed}: {'OK  ' if not problems else 'MISS'} {d['verdict']:16s} "
                      f"{'+'.join(row['causes']) or '-':40s} {t2 - t1:5.1f} s {problems if problems else ''}", flush=True)
    print(f"\nhit rate {hits}/{total}; intervals holding the truth {covered}/{intervals}"
          + (f" ({100 * covered / intervals:.0f} %)" if intervals else ""))
    for m in misses:
        print("  miss:", m)
    return 0


if __name__ == "__main__":
    sys.exit(main())
