"""One request at a time: the service's own cost per GET, without a crowd of readers.

Starts the stack of the tests (emulator, rig process, API over real TCP, SQLite), runs a 2-point
sweep, then times 40 sequential GETs per endpoint. ``python -m bench.request_latency``
(docs/reliability.md, "Load")."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    from tests.stack import rig_stack

    with tempfile.TemporaryDirectory() as d, rig_stack(Path(d)) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        for path in (f"/api/sweeps/{sid}", "/api/health", "/api/sweeps", f"/api/sweeps/{sid}/points/0"):
            ts = []
            for _ in range(40):
                t0 = time.perf_counter()
                r = st.http.get(path)
                ts.append((time.perf_counter() - t0) * 1e3)
                if r.status_code != 200:
                    raise SystemExit(f"GET {path}: {r.status_code} {r.text[:200]}")
            print(f"GET {path:28s} median {statistics.median(ts):6.1f} ms  max {max(ts):6.1f} ms")


if __name__ == "__main__":  # the live simulator's spawned process re-imports this module
    main()
