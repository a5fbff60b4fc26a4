"""Hit rates and interval coverage of the diagnosis over seeded hidden-effect sweeps.

``python -m bench.diagnose_rates [--seeds 1 2 3] [--grid small|paper] [--chain-bias] [--kinds pair triple ...]
[--cases NAME ...] [--out FILE]``; ``python -m bench.diagnose_rates --summarize FILE`` prints the
Markdown table of docs/diagnosis.md §8 from the JSON lines of earlier runs.

``--source independent [--size small|full]`` measures the sweeps on the independent generator
(tests/independent: its own physics, integrator, measurement chain and file writer, no code shared
with rig/) instead of the emulator: singles on all three record quantities, pairs, triples and
chain effects (tests/independent/cases.py), on the small grid. ``--size small`` (each cause once,
the quantity rotating; 2 pairs, 1 triple, 4 chain cases) runs in a few minutes per seed.

Every case of tests/diagnose_cases.py (each single cause, the pairs, the
triples, an effect outside the catalogue, a bad run, 3 % noise) is measured
on the emulated rig for each seed and diagnosed; a line per case and seed
says whether the result is right (tests/diagnose_cases.check) and, for every
hidden parameter, whether its 95 % interval holds the truth. With
``--chain-bias`` each sweep also carries a systematic chain error drawn up to
3x the chain's constants (amplitude +-0.45 %, timing +-20 us ~ 0.15 deg at
20 Hz), which the diagnosis is not told. The summary gives the hit rate and
the coverage; results are appended as JSON lines to ``--out``. Cases run in
the order pairs, triples, special cases, singles (``--kinds`` picks), each over
all seeds before the next, so a run stopped early still has every seed of the
multi-cause truths.
"""

from __future__ import annotations

import argparse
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
        return original(folder, effects, s, points=points, periods=periods, timeout_s=timeout_s,
                        record_hook=sf.chain_bias(gain, delay, then=record_hook))

    return biased, {"gain": gain, "delay_s": delay}


KINDS = ("pair", "triple", "special", "chain", "single")


def kind(case) -> str:
    if case.expect != "named":
        return "special"
    return {1: "single", 2: "pair", 3: "triple"}[len(case.causes)]


def summarize(rows: list[dict]) -> str:
    """The Markdown table: per kind of truth and chain bias, hit rate and interval coverage."""
    lines = ["| truth | chain bias | seeds | right | confident and wrong | intervals holding the truth |",
             "|---|---|---|---|---|---|"]
    groups: dict = {}
    for r in rows:
        kd = r.get("kind", "single")
        label = f"{kd} ({r['quantity']})" if kd == "single" and r.get("quantity") else kd
        if r.get("source") == "independent":
            label += ", independent"
        k = (KINDS.index(kd), label, r["chain_bias"] is not None)
        groups.setdefault(k, []).append(r)
    for (_, k, biased), rs in sorted(groups.items()):
        seeds = sorted({r["seed"] for r in rs})
        right = sum(r["ok"] for r in rs)
        wrong = sum(1 for r in rs if not r["ok"] and r["verdict"] == "explained")
        cov = [c for r in rs for c in r["covered"]]
        lines.append(f"| {k} | {'up to 3x' if biased else 'none'} | {', '.join(map(str, seeds))} | {right} of {len(rs)} | "
                     f"{wrong} | {sum(cov)} of {len(cov)}" + (f" ({100 * sum(cov) / len(cov):.0f} %)" if cov else "") + " |")
    misses = [r for r in rows if not r["ok"]]
    if misses:
        lines.append("")
        lines.append("Misses:")
        for r in misses:
            lines.append(f"- {r['case']}, seed {r['seed']}{' (chain bias)' if r['chain_bias'] else ''}: verdict "
                         f"{r['verdict']}, named {'+'.join(r['causes']) or 'nothing'}"
                         + (f", ambiguous {[ '+'.join(x) for x in r['ambiguous']]}" if r["ambiguous"] else "")
                         + f"; {'; '.join(r['problems'])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.diagnose_rates")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--grid", choices=("small", "paper"), default="small")
    ap.add_argument("--chain-bias", action="store_true")
    ap.add_argument("--cases", nargs="*", default=None)
    ap.add_argument("--kinds", nargs="*", choices=KINDS, default=None, help="kinds of truth to run (default: all)")
    ap.add_argument("--out", default="diagnose_rates.jsonl")
    ap.add_argument("--summarize", metavar="FILE", default=None, help="only print the table of FILE's results")
    ap.add_argument("--source", choices=("emulator", "independent"), default="emulator",
                    help="who measures the sweeps: the emulated rig (default) or tests/independent's generator")
    ap.add_argument("--size", choices=("small", "full"), default="full", help="independent source: how many cases")
    a = ap.parse_args(argv)
    if a.summarize:
        with open(a.summarize, encoding="utf-8") as fh:
            print(summarize([json.loads(line) for line in fh if line.strip()]))
        return 0
    if a.source == "independent":
        return run_independent(a)
    params = load_params()
    kinds = a.kinds or list(KINDS)
    cases = [c for c in dc.all_cases() if (not a.cases or c.name in a.cases) and kind(c) in kinds]
    cases.sort(key=lambda c: kinds.index(kind(c)))
    points = sf.grid(**dc.SMALL_GRID) if a.grid == "small" else sf.grid()
    hits = total = covered = intervals = 0
    misses = []
    rows = []
    with open(a.out, "a", encoding="utf-8") as out:
        for case in cases:
            for seed in a.seeds:
                bias = None
                if case.bias is not None:  # the case carries its own chain bias: no second one on top
                    bias = {"gain": case.bias[0], "delay_s": case.bias[1]}
                elif a.chain_bias:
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
                row = {"case": case.name, "kind": kind(case), "seed": seed, "grid": a.grid, "chain_bias": bias, "effects": effects,
                       "verdict": d["verdict"], "causes": [c["cause"] for c in d["causes"]],
                       "ambiguous": [[c["cause"] for c in x["causes"]] for x in d["ambiguous"]],
                       "outliers": [o["file"] for o in d["outliers"]], "ok": not problems, "problems": problems,
                       "covered": cov, "sweep_s": t1 - t0, "diagnose_s": t2 - t1}
                rows.append(row)
                out.write(json.dumps(row) + "\n")
                out.flush()
                print(f"{case.name:55s} seed {seed}: {'OK  ' if not problems else 'MISS'} {d['verdict']:16s} "
                      f"{'+'.join(row['causes']) or '-':40s} {t2 - t1:5.1f} s {problems if problems else ''}", flush=True)
    print(f"\nhit rate {hits}/{total}; intervals holding the truth {covered}/{intervals}"
          + (f" ({100 * covered / intervals:.0f} %)" if intervals else ""))
    for m in misses:
        print("  miss:", m)
    print()
    print(summarize(rows))
    return 0


def _coverage(d: dict, effects: dict) -> list[bool]:
    cov = []
    for c in d["causes"]:
        for fld, (lo, hi) in c["interval"].items():
            if fld in effects:
                cov.append(bool(lo is not None and hi is not None and lo <= effects[fld] <= hi))
    return cov


def run_independent(a) -> int:
    """Every case of tests/independent/cases.py for each seed, measured on the independent generator."""
    from tests.independent import cases as ic

    kinds = a.kinds or list(KINDS)
    cases = [c for c in ic.all_cases(a.size) if (not a.cases or c.name in a.cases) and c.kind in kinds]
    points = sf.grid(**ic.SMALL_GRID) if a.grid == "small" else sf.grid()
    rows = []
    with open(a.out, "a", encoding="utf-8") as out:
        for case in cases:
            params = load_params(overrides=case.diagnose_overrides or None)
            check_case = dc.Case(case.name, case.causes, None, case.expect)
            for seed in a.seeds:
                with tempfile.TemporaryDirectory() as tmp:
                    t0 = time.perf_counter()
                    truth = ic.make_case_sweep(case, Path(tmp) / "sweep", seed, points=points)
                    t1 = time.perf_counter()
                    d = diagnose(load_sweep(Path(tmp) / "sweep"), params).to_dict()
                    t2 = time.perf_counter()
                effects = truth["effects"]
                problems = dc.check(check_case, d, effects)
                row = {"case": case.name, "kind": case.kind, "source": "independent", "quantity": case.quantity,
                       "chain": case.chain, "seed": seed, "grid": a.grid, "chain_bias": None, "effects": effects,
                       "verdict": d["verdict"], "causes": [c["cause"] for c in d["causes"]],
                       "ambiguous": [[c["cause"] for c in x["causes"]] for x in d["ambiguous"]],
                       "outliers": [o["file"] for o in d["outliers"]], "ok": not problems, "problems": problems,
                       "covered": _coverage(d, effects), "sweep_s": t1 - t0, "diagnose_s": t2 - t1}
                rows.append(row)
                out.write(json.dumps(row) + "\n")
                out.flush()
                print(f"{case.name:55s} seed {seed}: {'OK  ' if not problems else 'MISS'} {d['verdict']:16s} "
                      f"{'+'.join(row['causes']) or '-':40s} gen {t1 - t0:4.1f} s diag {t2 - t1:5.1f} s "
                      f"{problems if problems else ''}", flush=True)
    hits = sum(r["ok"] for r in rows)
    wrong = sum(1 for r in rows if not r["ok"] and r["verdict"] == "explained")
    cov = [c for r in rows for c in r["covered"]]
    print(f"\nindependent source, size {a.size}: hit rate {hits}/{len(rows)}; confident and wrong {wrong}; "
          f"intervals holding the truth {sum(cov)}/{len(cov)}" + (f" ({100 * sum(cov) / len(cov):.0f} %)" if cov else ""))
    print()
    print(summarize(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
