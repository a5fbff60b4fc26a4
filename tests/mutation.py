"""``make mutate``: mutation testing with mutmut, then the score per module.

    python -m tests.mutation                 # every module in [tool.mutmut] only_mutate
    python -m tests.mutation rig.plc.client  # one module (mutant names start with it)
    python -m tests.mutation --score         # only print the score of the last run

mutmut keeps its results in mutants/, so an interrupted run continues where it stopped and a
re-run re-tests only functions that changed. Not part of ``make test``: it runs the focused test
selection of pyproject.toml once per mutant (docs/reliability.md, "Mutation testing").
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections import Counter, defaultdict

MODULES = ["rig.plc.client", "rig.sim.program", "rig.sweep.runner", "rig.diagnose.rules"]
_LINE = re.compile(r"^\s*(?P<name>[\w.ǁ]+__mutmut_\d+): (?P<status>.+?)\s*$")


def _mutmut(*args: str) -> subprocess.CompletedProcess:
    exe = os.path.join(os.path.dirname(sys.executable), "mutmut")
    return subprocess.run([exe, *args], text=True, capture_output=args[0] == "results", check=False)


def results() -> dict[str, Counter]:
    out = _mutmut("results", "--all", "true")
    by_module: dict[str, Counter] = defaultdict(Counter)
    for line in out.stdout.splitlines():
        m = _LINE.match(line)
        if m:
            module = m["name"].split(".x")[0].split("ǁ")[0]
            module = next((mod for mod in MODULES if m["name"].startswith(mod + ".")), module)
            by_module[module][m["status"]] += 1
    return by_module


def print_score(by_module: dict[str, Counter]) -> int:
    """Score = killed / (killed + survived + timeout); 'no tests' and skipped are listed apart."""
    total: Counter = Counter()
    print(f"{'module':28s} {'mutants':>7s} {'killed':>7s} {'survived':>8s} {'timeout':>7s} {'no tests':>8s} {'score':>6s}")
    for module in sorted(by_module):
        c = by_module[module]
        total.update(c)
        print(_row(module, c))
    print(_row("all", total))
    survivors = total["survived"]
    print(f"\n{survivors} survived: `mutmut results` lists them, `mutmut show NAME` shows one "
          "(run from the repository root).")
    return 0


def _row(name: str, c: Counter) -> str:
    tested = c["killed"] + c["survived"] + c["timeout"]
    score = f"{100 * c['killed'] / tested:5.1f}%" if tested else "   -  "
    return (f"{name:28s} {sum(c.values()):7d} {c['killed']:7d} {c['survived']:8d} {c['timeout']:7d} "
            f"{c['no tests']:8d} {score:>6s}")


def main(argv: list[str]) -> int:
    if argv[:1] == ["--score"]:
        return print_score(results())
    wanted = argv or MODULES
    unknown = [w for w in wanted if w not in MODULES]
    if unknown:
        print(f"unknown module(s) {', '.join(unknown)}; choose from {', '.join(MODULES)}", file=sys.stderr)
        return 2
    children = os.environ.get("MUTATE_CHILDREN", "2")
    rc = _mutmut("run", "--max-children", children, *[f"{w}.*" for w in wanted]).returncode
    print_score(results())
    return rc


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
