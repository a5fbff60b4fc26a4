"""``make bench``: every bench/bench_*.py module's run(), in turn.

Timings are medians of repeats on a shared, noisy machine; each benchmark
prints a ratio against a baseline measured in the same run.
Run one with ``python -m bench NAME`` (e.g. ``python -m bench model``).
"""

import importlib
import pkgutil
import sys
import time
from pathlib import Path


def main(argv):
    names = sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)]) if m.name.startswith("bench_"))
    wanted = [f"bench_{a}" if not a.startswith("bench_") else a for a in argv]
    for name in wanted or names:
        if name not in names:
            print(f"no benchmark {name!r}; have {', '.join(names)}", file=sys.stderr)
            return 2
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        importlib.import_module(f"bench.{name}").run()
        print(f"({name} took {time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
