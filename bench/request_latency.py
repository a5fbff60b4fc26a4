"""One request at a time: the service's own cost per GET, without a crowd of readers.

Starts the stack of the tests (emulator, rig core, API over real TCP, SQLite, all in this
process), runs a 2-point sweep, then sends ``N`` (40) sequential GETs per endpoint, once without
and once with the ETag (a 304). Prints the median and max wall time and the CPU time per request
of each thread group, from ``/proc/self/task/*/stat`` (10 ms ticks summed over the N requests):
the API's event loop (uvicorn's thread), the API's worker threads, the client (httpx, this
thread) and the rest (emulated PLC, heartbeat, rig threads). ``python -m bench.request_latency``
(docs/reliability.md, "Load")."""

from __future__ import annotations

import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

N = int(os.environ.get("N", "40"))


def _ticks() -> dict[int, int]:
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = int(fields[11]) + int(fields[12])  # utime + stime
    return out


def main() -> None:
    from tests.stack import rig_stack

    tick_ms = 1000 / os.sysconf("SC_CLK_TCK")
    print(f"load average {', '.join(f'{x:.1f}' for x in os.getloadavg())}; {N} sequential GETs each")
    with tempfile.TemporaryDirectory() as d, rig_stack(Path(d)) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        loop_tid, client_tid = st.thread.native_id, threading.get_native_id()
        for path in (f"/api/sweeps/{sid}", "/api/health", "/api/sweeps", f"/api/sweeps/{sid}/points/0"):
            etag = st.http.get(path).headers.get("etag")
            for conditional in (False, True):
                if conditional and etag is None:
                    continue
                headers = {"If-None-Match": etag} if conditional else {}
                ts = []
                names = {t.native_id: t.name for t in threading.enumerate()}
                t0 = _ticks()
                for _ in range(N):
                    w0 = time.perf_counter()
                    r = st.http.get(path, headers=headers)
                    ts.append((time.perf_counter() - w0) * 1e3)
                    if r.status_code not in (200, 304):
                        raise SystemExit(f"GET {path}: {r.status_code} {r.text[:200]}")
                t1 = _ticks()
                names.update({t.native_id: t.name for t in threading.enumerate()})
                groups = {"loop": 0.0, "workers": 0.0, "client": 0.0, "rest": 0.0}
                for tid, v in t1.items():
                    ms = (v - t0.get(tid, 0)) * tick_ms / N
                    g = ("loop" if tid == loop_tid else "client" if tid == client_tid
                         else "workers" if names.get(tid, "").startswith("AnyIO worker") else "rest")
                    groups[g] += ms
                print(f"GET {path:26s} {r.status_code}  median {statistics.median(ts):6.1f} ms  max {max(ts):6.1f} ms"
                      f"  CPU/request: loop {groups['loop']:5.2f}, workers {groups['workers']:5.2f}, "
                      f"client {groups['client']:5.2f}, rest {groups['rest']:5.2f} ms")


if __name__ == "__main__":  # the live simulator's spawned process re-imports this module
    main()
