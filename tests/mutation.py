"""``make mutate``: mutation testing with mutmut, then the score per module.

    python -m tests.mutation                   # the focused set (FOCUS below)
    python -m tests.mutation rig.sweep.runner  # a whole module, or mutmut name patterns
    python -m tests.mutation --score [...]     # only print the score of the last run

mutmut keeps its results in mutants/, so an interrupted run continues where it stopped and a
re-run re-tests only functions that changed. Not part of ``make test``: it runs the focused test
selection of pyproject.toml once per mutant (docs/reliability.md, "Mutation testing").
"""

from __future__ import annotations

import fnmatch
import os
import re
import subprocess
import sys
from collections import Counter, defaultdict

MODULES = ["rig.plc.client", "rig.sim.program", "rig.sim.program_io", "rig.sweep.runner", "rig.diagnose.rules"]
# What `make mutate` runs: the client's upload and start path, the whole emulated PLC program, the
# diagnosis' decision rules, and every SweepRunner method (its control and failure paths, tested in
# milliseconds by tests/unit/test_sweep_runner_safety.py). The rest of the client (reconnect, heartbeat
# supervisor) and the runner's Progress need the slow stack tests; name them to run them too,
# e.g. `python -m tests.mutation rig.sweep.runner` (docs/reliability.md).
FOCUS = [
    *(f"rig.plc.client.xǁPlcClientǁ{f}__mutmut_*" for f in
      ("upload_tables", "start_run", "_command", "_read_chunked", "_write_chunked", "upload_volts")),
    "rig.plc.client.x_validate_counts__mutmut_*",
    "rig.plc.client.x__valve_mask__mutmut_*",
    "rig.sim.program.*",
    "rig.sim.program_io.*",  # OB35's inputs and the OB1 checksum engine, split from program.py (issue 26)
    "rig.diagnose.rules.*",
    "rig.sweep.runner.xǁSweepRunnerǁ*",
]
_LINE = re.compile(r"^\s*(?P<name>\S+__mutmut_\d+): (?P<status>.+?)\s*$")
TESTED = ("killed", "survived", "timeout", "suspicious", "segfault")


def _mutmut(*args: str) -> subprocess.CompletedProcess:
    exe = os.path.join(os.path.dirname(sys.executable), "mutmut")
    return subprocess.run([exe, *args], text=True, capture_output=args[0] == "results", check=False)


def results(patterns: list[str]) -> dict[str, Counter]:
    """Status counts per function group of the mutants that match ``patterns``."""
    out = _mutmut("results", "--all", "true")
    by_group: dict[str, Counter] = defaultdict(Counter)
    for line in out.stdout.splitlines():
        m = _LINE.match(line)
        if m and any(fnmatch.fnmatchcase(m["name"], p) for p in patterns):
            module = next((mod for mod in MODULES if m["name"].startswith(mod + ".")), "?")
            by_group[module][m["status"]] += 1
    return by_group


def print_score(by_group: dict[str, Counter]) -> None:
    """Score = killed / mutants tested (killed, survived, timeout, ...); 'no tests' and 'not checked' apart."""
    total: Counter = Counter()
    cols = ["killed", "survived", "timeout", "no tests", "not checked"]
    print(f"{'module':26s} {'mutants':>7s} " + " ".join(f"{c:>11s}" for c in cols) + f" {'score':>7s}")
    for group in sorted(by_group):
        total.update(by_group[group])
        print(_row(group, by_group[group], cols))
    print(_row("all", total, cols))
    other = {k: v for k, v in total.items() if k not in cols}
    if other:
        print("other statuses:", ", ".join(f"{k} {v}" for k, v in sorted(other.items())))
    print(f"\n{total['survived']} survived: `.venv/bin/mutmut results` lists them, `.venv/bin/mutmut show NAME` "
          "shows one (from the repository root).")


def _row(name: str, c: Counter, cols: list[str]) -> str:
    tested = sum(c[k] for k in TESTED)
    score = f"{100 * c['killed'] / tested:6.1f}%" if tested else "      -"
    return f"{name:26s} {sum(c.values()):7d} " + " ".join(f"{c[k]:11d}" for k in cols) + f" {score}"


def main(argv: list[str]) -> int:
    score_only = argv[:1] == ["--score"]
    args = argv[1:] if score_only else argv
    patterns = [f"{a}.*" if a in MODULES else a for a in args] or FOCUS
    rc = 0
    if not score_only:
        children = os.environ.get("MUTATE_CHILDREN", "2")
        rc = _mutmut("run", "--max-children", children, *patterns).returncode
    print_score(results(patterns))
    return rc


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
