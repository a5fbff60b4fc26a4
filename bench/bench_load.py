"""Load on the service while a sweep runs at real time: API latency, SSE events dropped, and
whether the heartbeat and the PLC cycle kept time (issues 8 and 14).

Four processes, loopback only, bounded in count and time:
- the emulated PLC (rig/sim) at time scale 1, in a process of its own: on the rig it is
  separate hardware, so its cycle thread must not share anyone's interpreter lock. It records
  when each heartbeat write arrived, which is what its watchdog sees;
- the rig process (PLC client with its heartbeat, e-stop channel, runner, writable store), as
  ``rig serve`` starts it;
- the API process (read-only store, the event log's tail, uvicorn): this process;
- the load: ``READERS`` tasks polling the API (the sweep, health, the list) with a
  ``READER_PAUSE_S`` pause, and ``LISTENERS`` SSE clients following ``/api/events``, in one
  asyncio process. The listeners connect first, then the load process starts the sweep; it
  ends when every listener has seen the sweep end, or after ``MAX_S``.

Figures: p50/p99 latency per call and overall, requests and 5xx, events published (the store's
live log) and each listener's missing ids, the largest gap between two heartbeats as they
arrived at the PLC, the PLC's watchdog flag and fault, and its late cycles.
``python -m bench load`` prints them; tests/perf/test_load.py asserts on the same run.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing
import os
import tempfile
import threading
import time
from pathlib import Path

READERS = 100
LISTENERS = 20
READER_PAUSE_S = 0.05
MAX_S = 150.0
SWEEP = {"frequencies_hz": [50, 40, 30, 20, 10], "commands_pct": [60], "periods": 8, "label": "load"}
# issue 14's dashboard profile: a real-time sweep of at least 20 points
SWEEP_20 = {"frequencies_hz": [50, 45, 40, 35, 30], "commands_pct": [40, 60, 80, 100], "periods": 8, "label": "load 20"}
ESTOP_PRESSES = 5
ESTOP_PAUSE_S = 0.2
FINAL = ("done", "failed", "aborted")


# ------------------------------------------------------------------ the PLC, in its own process


def _nice(n: int) -> None:
    try:
        os.nice(n)
    except OSError:  # not allowed (not root): run at the default priority
        pass


def _emulator_main(conn, export_dir: str) -> None:
    from rig.sim.emulator import EmulatedPlc

    _nice(-10)  # the PLC is hardware of its own: the load on the host's cores must not starve it
    import sys

    from rig.sim.emulator import S7_SWITCH_INTERVAL_S

    sys.setswitchinterval(S7_SWITCH_INTERVAL_S)  # as `rig emulator` runs it: see rig.sim.emulator

    from rig.plc import interface as I

    emu = EmulatedPlc(export_dir=export_dir, time_scale=1.0).start()
    beats: list[float] = []  # when each heartbeat write arrived at the PLC (time.monotonic: one clock for all processes)
    beats_lock = threading.Lock()
    running = threading.Event()
    running.set()

    def collect_heartbeats():  # the PLC's side: what its watchdog sees, whichever process beats
        last = 0.0
        while running.is_set():
            new = [w.wall for w in emu.control_writes() if w.start == I.CTL_HEARTBEAT and w.wall > last]
            if new:
                last = new[-1]
                with beats_lock:
                    beats.extend(new)
            time.sleep(0.02)

    threading.Thread(target=collect_heartbeats, daemon=True).start()
    conn.send(emu.port)
    try:
        while True:
            cmd = conn.recv()
            if cmd == "stop":
                break
            st = emu.status()
            with beats_lock:
                new_beats = beats[:]
                beats.clear()
            conn.send({"late_cycles": emu.late_cycles, "cycle_count": emu.cycle_count, "flags": int(st.flags),
                       "fault": int(st.fault), "state": int(st.state), "outputs": list(emu.outputs),
                       "heartbeat_seen": st.heartbeat_seen, "error": repr(emu.error) if emu.error else None,
                       "heartbeats": new_beats})
    finally:
        running.clear()
        emu.stop()
        conn.send("stopped")


class RemoteEmulator:
    """EmulatedPlc in a spawned process; ``status()`` asks it for its flags and late cycles."""

    def __init__(self, export_dir: Path):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._lock = threading.Lock()
        self.proc = ctx.Process(target=_emulator_main, args=(child, str(export_dir)), daemon=True)
        self.proc.start()
        if not self._conn.poll(60):
            self.proc.kill()
            raise RuntimeError("the emulator process did not start")
        self.port = self._conn.recv()

    def status(self) -> dict:
        with self._lock:
            self._conn.send("status")
            return self._conn.recv()

    def stop(self) -> None:
        with self._lock:
            try:
                self._conn.send("stop")
                self._conn.poll(15)
            except (OSError, EOFError):
                pass
        self.proc.join(15)
        if self.proc.is_alive():
            self.proc.kill()


# ------------------------------------------------------------------ the load, in its own process


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


async def _load(url: str, token: str, readers: int, listeners: int, pause_s: float, max_s: float,
                sweep: dict, presses: int) -> dict:
    import httpx

    from bench.raw_http import RawConnection, one_request

    host, port = url.removeprefix("http://").rsplit(":", 1)
    port = int(port)
    auth = {"Authorization": f"Bearer {token}"}
    limits = httpx.Limits(max_connections=readers + listeners + 10, max_keepalive_connections=readers + listeners + 10)
    stop = asyncio.Event()
    sid_box: dict = {}
    streams: list[dict] = [{"first_after": None, "ids": [], "kinds": [], "end": False, "error": None} for _ in range(listeners)]
    connected = asyncio.Semaphore(0)
    lat: dict[str, list[float]] = {"sweep": [], "health": [], "list": [], "point": []}
    codes: dict[int, int] = {}
    errors: list[str] = []
    trace: list[tuple[float, float, str, int]] = []  # (start since the sweep began, latency, endpoint, status)

    async with httpx.AsyncClient(base_url=url, timeout=30, limits=limits) as client:

        async def listen(k: int):
            rec = streams[k]
            try:
                async with client.stream("GET", "/api/events", timeout=httpx.Timeout(30, read=max_s)) as resp:
                    kind, ev_id, said = None, None, False
                    async for line in resp.aiter_lines():
                        if line.startswith(": connected, last id "):
                            rec["first_after"] = int(line.rsplit(" ", 1)[1])
                            connected.release()
                            said = True
                        elif line.startswith("id: "):
                            ev_id = int(line[4:])
                        elif line.startswith("event: "):
                            kind = line[7:]
                        elif line.startswith("data: ") and ev_id is not None:
                            rec["ids"].append(ev_id)
                            rec["kinds"].append(kind)
                            if kind == "sweep_state":
                                data = json.loads(line[6:])
                                if data.get("sweep_id") == sid_box.get("sid") and data.get("state") in FINAL:
                                    rec["end"] = True
                                    return
                        if stop.is_set():
                            return
                    if not said:
                        connected.release()
            except Exception as err:  # noqa: BLE001 - reported, and the test fails on it
                rec["error"] = f"{type(err).__name__}: {err}"
                connected.release()

        async def read(k: int):
            # what a dashboard asks: the sweep, health, the list, and now and then the point it shows;
            # like a browser's cache it sends the ETag it holds (a 304 when nothing changed). One
            # keep-alive connection each, with the lean client (bench.raw_http): httpx cost as much
            # CPU per request as the service, on the same 2 cores.
            conn = RawConnection(host, port)
            paths = [("sweep", f"/api/sweeps/{sid_box['sid']}"), ("health", "/api/health"), ("list", "/api/sweeps"),
                     ("sweep", f"/api/sweeps/{sid_box['sid']}"), ("health", "/api/health"),
                     ("point", f"/api/sweeps/{sid_box['sid']}/points/0")]
            etags: dict[str, str] = {}
            i = k
            # independent clients: each starts at its own phase of the poll interval, not all 100
            # in the same millisecond (a synchronised start measured its own burst: 100 cold
            # requests at once, 4-8 % of a dashboard run's requests)
            await asyncio.sleep(pause_s * k / readers)
            while not stop.is_set():
                name, path = paths[i % len(paths)]
                i += 1
                t0 = time.perf_counter()
                try:
                    r = await conn.request("GET", path, {"If-None-Match": etags[path]} if path in etags else None)
                    lat[name].append(time.perf_counter() - t0)
                    trace.append((t0 - t_sweep_pc, time.perf_counter() - t0, name, r.status))
                    codes[r.status] = codes.get(r.status, 0) + 1
                    if "etag" in r.headers:
                        etags[path] = r.headers["etag"]
                except Exception as err:  # noqa: BLE001
                    errors.append(f"{path}: {type(err).__name__}: {err}")
                    await conn.close()
                await asyncio.sleep(pause_s)
            await conn.close()

        t_start = time.monotonic()
        tasks = [asyncio.create_task(listen(k)) for k in range(listeners)]
        for _ in range(listeners):
            await asyncio.wait_for(connected.acquire(), 30)
        r = await client.post("/api/sweeps", json=sweep, headers=auth)
        r.raise_for_status()
        sid_box["sid"] = r.json()["id"]
        t_sweep = time.monotonic()
        t_sweep_pc = time.perf_counter()
        tasks += [asyncio.create_task(read(k)) for k in range(readers)]

        client_lag: list[float] = []  # this process's own loop lag: its share of every latency measured

        async def own_lag():
            while not stop.is_set():
                t0 = time.perf_counter()
                await asyncio.sleep(0.01)
                client_lag.append(time.perf_counter() - t0 - 0.01)

        tasks.append(asyncio.create_task(own_lag()))

        async def until_end():
            while not all(s["end"] or s["error"] for s in streams):
                if time.monotonic() - t_start > max_s:
                    return
                await asyncio.sleep(0.05)

        await until_end()
        t_end = time.monotonic()
        # e-stop while the readers still poll: no token, and answered past the crowd of GETs
        estop_ms, estop_codes = [], []
        listener_ms, listener_codes = [], []
        # The answer is sent after the PLC acknowledged the e-stop write (PlcClient.estop), so the
        # round trip bounds the time from request to PLC acknowledgement. Each press goes both
        # ways, in turn: the rig process's own listener (POST /estop, bearer token;
        # rig.sweep.estop_http) and the API's /api/estop. Each on a connection of its own, connect timed too.
        health = await client.get("/api/health")
        listener_port = (health.json().get("estop_listener") or {}).get("port")
        for _ in range(presses):
            if listener_port:
                t0 = time.perf_counter()
                r = await one_request(host, listener_port, "POST", "/estop", auth)
                listener_ms.append((time.perf_counter() - t0) * 1e3)
                listener_codes.append(r.status)
                await asyncio.sleep(ESTOP_PAUSE_S / 2)
            t0 = time.perf_counter()
            r = await one_request(host, port, "POST", "/api/estop")
            estop_ms.append((time.perf_counter() - t0) * 1e3)
            estop_codes.append(r.status)
            await asyncio.sleep(ESTOP_PAUSE_S / 2 if listener_port else ESTOP_PAUSE_S)
        reset = await client.post("/api/reset", headers=auth)
        stop.set()
        await asyncio.wait(tasks, timeout=30)
        for t in tasks:
            t.cancel()
    everything = [x for v in lat.values() for x in v]
    return {
        "sid": sid_box["sid"],
        "duration_s": t_end - t_sweep,
        "requests": len(everything),
        "codes": codes,
        "errors": errors[:20],
        "n_errors": len(errors),
        "latency_ms": {name: {"n": len(v), "p50": _pct(v, 50) * 1e3, "p99": _pct(v, 99) * 1e3, "max": max(v, default=0) * 1e3}
                       for name, v in {**lat, "all": everything}.items()},
        "streams": streams,
        "estop_ms": estop_ms,
        "estop_codes": estop_codes,
        "listener_ms": listener_ms,
        "listener_codes": listener_codes,
        "reset_code": reset.status_code,
        "trace": trace,
        "t_sweep_pc": t_sweep_pc,
        "client_lag_ms": {"p99": _pct(client_lag, 99) * 1e3, "max": max(client_lag, default=0) * 1e3},
    }


def _load_main(conn, *args) -> None:
    conn.send(asyncio.run(_load(*args)))


# ------------------------------------------------------------------ one run


class ServedStack:
    """The service as ``rig serve --workers N`` runs it, in a process tree of its own (the rig
    process and N API workers; with N = 1 the API is in rig serve's own process), against the
    emulated PLC of the bench. What run_load needs of a stack: ``url``, the database's path, and
    a sweep's resource."""

    def __init__(self, tmp: Path, emulator: "RemoteEmulator", workers: int, token: str):
        import socket
        import subprocess
        import sys

        import httpx

        def free_port() -> int:
            with socket.socket() as sk:
                sk.bind(("127.0.0.1", 0))
                return sk.getsockname()[1]

        port = free_port()
        self.emulator = emulator
        self.database = tmp / "rig.db"
        config = tmp / "serve.toml"
        config.write_text(f"[service]\nestop_port = 0\napi_workers = {workers}\nexport_root = \"{tmp / 'sweeps'}\"\n")
        self.url = f"http://127.0.0.1:{port}"
        self.log = open(tmp / "serve.log", "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from rig.cli import main; sys.exit(main(sys.argv[1:]))", "serve", "--config", str(config), "--port", str(port), "--db", str(self.database),
             "--export-dir", str(tmp / "exports"), "--plc", f"127.0.0.1:{emulator.port}"],
            env={**os.environ, "RIG_API_TOKEN": token}, stdout=self.log, stderr=subprocess.STDOUT)
        self.http = httpx.Client(base_url=self.url, timeout=30)
        deadline = time.monotonic() + 120
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"rig serve exited with {self.proc.returncode}: {(tmp / 'serve.log').read_text()[-2000:]}")
            try:
                if self.http.get("/api/health").json()["plc"]["connected"]:
                    break
            except (httpx.HTTPError, KeyError, ValueError):
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("rig serve did not come up within 120 s")
            time.sleep(0.2)

    def sweep(self, sid: int) -> dict:
        return self.http.get(f"/api/sweeps/{sid}").json()

    def close(self) -> None:
        import signal

        self.http.close()
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except Exception:  # noqa: BLE001 - a bench: make sure nothing is left
            self.proc.kill()
        self.log.close()
        self.emulator.stop()


class _Published:
    def __init__(self, id_: int, kind: str, data: dict):
        self.id, self.kind, self.data = id_, kind, data


def run_load(tmp: Path, readers: int = READERS, listeners: int = LISTENERS, pause_s: float = READER_PAUSE_S,
             max_s: float = MAX_S, sweep: dict = SWEEP, presses: int = ESTOP_PRESSES) -> dict:
    from rig.store import Store
    from tests.presence import PresenceKeeper
    from tests.stack import TOKEN, rig_stack

    emu = RemoteEmulator(tmp / "exports")
    # the layout of `rig serve`: the rig process (PLC client, heartbeat, runner) apart from this API
    # process; BENCH_LOAD_WORKERS=N runs `rig serve --workers N` itself in processes of its own
    workers = int(os.environ.get("BENCH_LOAD_WORKERS", "0"))
    # the rig process's own record of each beat (rig.plc.client.HEARTBEAT_TRACE_ENV), written when it stops
    beat_trace = tmp / "beats"
    os.environ["RIG_HEARTBEAT_TRACE"] = str(beat_trace)
    if workers:
        served = ServedStack(tmp, emu, workers, TOKEN)
        stack = contextlib.closing(served)
    else:
        stack = rig_stack(tmp, emulator=emu, rig_process=True)
    with stack as st:
        plc_before = emu.status()
        beats: list[float] = list(plc_before["heartbeats"])  # heartbeat arrivals at the PLC
        plc_samples: list[dict] = []
        done = threading.Event()

        def watch_plc():  # PLC side: the watchdog flag and fault, and the heartbeats' arrivals, 5 times a second
            while not done.is_set():
                s = emu.status()
                beats.extend(s["heartbeats"])
                plc_samples.append(s)
                time.sleep(0.2)

        threads = [threading.Thread(target=watch_plc, daemon=True)]
        for t in threads:
            t.start()
        # the sweep is attended, as one started from the dashboard is: an operator's presence
        # keeps it running (docs/service.md, "The operator's presence"), from this process, beside the load
        keeper = PresenceKeeper.for_service(st.url, TOKEN)
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_load_main, args=(child, st.url, TOKEN, readers, listeners, pause_s, max_s, sweep, presses),
                           daemon=True)
        t0 = time.monotonic()
        proc.start()
        # bounded: the sweep (max_s), then the presses (each bounded by the client's 30 s timeout,
        # a few seconds at worst on a saturated machine), then the readers' shutdown
        if not parent.poll(max_s + 60 + presses * 5):
            proc.kill()
            raise RuntimeError("the load process did not finish")
        load = parent.recv()
        proc.join(10)
        t1 = time.monotonic()
        keeper.stop()
        done.set()
        for t in threads:
            t.join(5)
        plc_after = emu.status()
        beats.extend(plc_after["heartbeats"])
        sweep = st.sweep(load["sid"])
        # the store's live event log: what the rig process published (independent of the API's tail)
        log_store = Store(st.database if workers else st.settings.service.database, readonly=True)
        try:
            published = [_Published(i, k, d) for i, _ts, k, d in log_store.stream_after(0, 10**6)]
        finally:
            log_store.close()
    for s in load["streams"]:
        after = s["first_after"] or 0
        end = s["ids"][-1] if s["ids"] else after
        expected = [e.id for e in published if after < e.id <= end]
        s["missing"] = sorted(set(expected) - set(s["ids"]))
        s["duplicates"] = len(s["ids"]) - len(set(s["ids"]))
        s["in_order"] = s["ids"] == sorted(s["ids"])
        s["n"] = len(s["ids"])
        del s["ids"], s["kinds"]
    final_ids = [e.id for e in published if e.kind == "sweep_state" and e.data.get("sweep_id") == load["sid"]
                 and e.data.get("state") in FINAL]
    os.environ.pop("RIG_HEARTBEAT_TRACE", None)
    times = sorted(t for t in beats if t0 <= t <= t1)
    gaps = [b - a for a, b in zip(times, times[1:])]
    sent = sorted((float(a), float(b)) for f in tmp.glob("beats.*") for line in f.read_text().split("\n") if line
                  for a, b in [line.split()] if t0 <= float(a) <= t1)
    sent_gaps = [b[0] - a[0] for a, b in zip(sent, sent[1:])]
    beat_ms = [(b - a) * 1e3 for a, b in sent]
    return {
        **load,
        "readers": readers,
        "listeners": listeners,
        "pause_s": pause_s,
        "sweep_state": sweep["state"],
        "sweep_reason": sweep["reason"],
        "points_done": sum(p["state"] == "done" for p in sweep["points"]),
        "points_total": len(sweep["points"]),
        "published": len(published),
        "final_event_id": final_ids[-1] if final_ids else None,
        "heartbeats": {"sent": len(times), "window_s": t1 - t0,
                       "rate_hz": (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0,
                       "max_gap_ms": max(gaps, default=float("inf")) * 1e3,
                       "p99_gap_ms": _pct(gaps, 99) * 1e3,
                       # where a late beat waited: before it went out (the rig process) or after (the PLC)
                       "sent_max_gap_ms": max(sent_gaps, default=float("nan")) * 1e3,
                       "sent_p99_gap_ms": _pct(sent_gaps, 99) * 1e3,
                       "beat_p99_ms": _pct(beat_ms, 99), "beat_max_ms": max(beat_ms, default=float("nan"))},
        "plc": {"late_cycles": plc_after["late_cycles"] - plc_before["late_cycles"],
                "watchdog_ever": any(p["flags"] & 1 for p in plc_samples + [plc_after]),
                "faults_seen": sorted({p["fault"] for p in plc_samples + [plc_after]}),
                "heartbeat_ok_always": all(p["flags"] & 8 for p in plc_samples),
                "samples": len(plc_samples), "error": plc_after["error"]},
    }


def report(r: dict) -> str:
    lat = r["latency_ms"]
    dropped = [len(s["missing"]) for s in r["streams"]]
    lines = [
        f"sweep {r['sid']}: {r['points_done']}/{r['points_total']} points {r['sweep_state']} in {r['duration_s']:.1f} s at real time",
        f"readers: {r['readers']}, each polling with a {r['pause_s'] * 1e3:g} ms pause -> {r['requests']} requests "
        f"({r['requests'] / r['duration_s']:.0f}/s), "
        f"status codes {dict(sorted(r['codes'].items()))}, {r['n_errors']} transport errors",
    ]
    for name in ("sweep", "health", "list", "point", "all"):
        v = lat[name]
        lines.append(f"  GET {name:<7} n={v['n']:>6}  p50 {v['p50']:7.1f} ms  p99 {v['p99']:7.1f} ms  max {v['max']:7.1f} ms")
    lines += [
        f"SSE: {len(r['streams'])} listeners, {r['published']} events published, events dropped per listener: "
        f"max {max(dropped, default=0)}, total {sum(dropped)}; every listener saw the end: "
        f"{all(s['end'] for s in r['streams'])}",
        f"heartbeat: {r['heartbeats']['rate_hz']:.2f} /s, largest gap {r['heartbeats']['max_gap_ms']:.0f} ms "
        f"(p99 {r['heartbeats']['p99_gap_ms']:.0f} ms; the watchdog trips at 500 ms); as the rig process started them: "
        f"largest gap {r['heartbeats']['sent_max_gap_ms']:.0f} ms (p99 {r['heartbeats']['sent_p99_gap_ms']:.0f} ms), "
        f"a beat's two round trips p99 {r['heartbeats']['beat_p99_ms']:.1f} ms, max {r['heartbeats']['beat_max_ms']:.1f} ms",
        f"e-stop through /api/estop under that load, request to PLC acknowledgement (HTTP round trip), {len(r['estop_ms'])} presses: "
        f"p50 {_pct(r['estop_ms'], 50):.1f} ms, p99 {_pct(r['estop_ms'], 99):.1f} ms, max {max(r['estop_ms']):.1f} ms, "
        f"codes {sorted(set(r['estop_codes']))}",
        (f"e-stop through the rig process's listener (POST /estop, its own port), {len(r['listener_ms'])} presses: "
         f"p50 {_pct(r['listener_ms'], 50):.1f} ms, p99 {_pct(r['listener_ms'], 99):.1f} ms, max {max(r['listener_ms']):.1f} ms, "
         f"codes {sorted(set(r['listener_codes']))}") if r["listener_ms"] else "e-stop listener: not listening",
        f"304 Not Modified: {r['codes'].get(304, 0)} of {r['requests']} requests",
        f"the load process's own event-loop lag (in every latency above): p99 {r['client_lag_ms']['p99']:.1f} ms, "
        f"max {r['client_lag_ms']['max']:.1f} ms",
        f"PLC: watchdog tripped {r['plc']['watchdog_ever']}, faults seen {r['plc']['faults_seen']}, "
        f"late cycles {r['plc']['late_cycles']}, heartbeat OK in every sample {r['plc']['heartbeat_ok_always']}",
    ]
    return "\n".join(lines)


PROFILES = {
    # each reader polls once a second, as the dashboard does (~100 requests/s), during a 20-point sweep
    "dashboard": {"pause_s": 1.0, "sweep": SWEEP_20, "presses": ESTOP_PRESSES},
    # each reader polls again 50 ms after its answer, as fast as the service goes; 30 e-stops under it
    "stress": {"pause_s": READER_PAUSE_S, "sweep": SWEEP, "presses": 30},
}
TARGETS = {  # issue 14
    "dashboard": "p99 < 100 ms every endpoint, 0 events dropped, largest heartbeat gap <= 150 ms",
    "stress": "e-stop p99 < 50 ms and max < 100 ms over >= 30 presses, heartbeat gap <= 200 ms, no watchdog trip",
}


def request_costs(repeats: int = 200) -> dict[str, float]:
    """CPU milliseconds per call of what a poll does in the service (no load, one thread): the
    store's sweep version, a cached and a rebuilt sweep resource, a point's curves, the list."""
    from tests.stack import rig_stack

    with tempfile.TemporaryDirectory() as tmp, rig_stack(Path(tmp)) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [20, 50], "commands_pct": [40, 100], "periods": 8}).json()["id"]
        st.wait_state(sid, {"done"})
        svc = st.service
        calls = {
            "sweep version (Store.sweep_version)": lambda: svc.store.sweep_version(sid),
            "sweep resource, cached": lambda: svc.sweep_json(sid),
            "sweep resource, rebuilt": lambda: (svc._views.clear(), svc.sweep_json(sid)),
            "point curves, cached": lambda: svc.point_json(sid, 0),
            "point curves, rebuilt": lambda: (svc._point_views.clear(), svc.point_json(sid, 0)),
            "list": svc.list_json,
        }
        out = {}
        for name, fn in calls.items():
            c0 = time.process_time()
            for _ in range(repeats):
                fn()
            out[name] = (time.process_time() - c0) / repeats * 1e3
        return out


def run(profiles=None) -> None:
    """Both profiles; ``BENCH_LOAD_PROFILE=stress`` (or ``dashboard``, or ``cost`` for the CPU
    cost per call of a poll's work in the service) runs one."""
    profiles = profiles or [p for p in os.environ.get("BENCH_LOAD_PROFILE", "").split(",") if p]
    if "cost" in profiles:
        print(f"CPU per call (load average {', '.join(f'{x:.1f}' for x in os.getloadavg())}):")
        for name, ms in request_costs().items():
            print(f"  {name:<38} {ms:6.3f} ms")
    for name, prof in PROFILES.items():
        if profiles and name not in profiles:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            r = run_load(Path(tmp), **prof)
        if os.environ.get("BENCH_LOAD_TRACE"):  # every request: start since the sweep began, latency, endpoint, status
            Path(f"{os.environ['BENCH_LOAD_TRACE']}.{name}.json").write_text(json.dumps(r["trace"]))
        sw = prof["sweep"]
        print(f"--- {name}: {READERS} readers, {LISTENERS} SSE listeners, real-time sweep "
              f"{len(sw['frequencies_hz'])} x {len(sw['commands_pct'])} points (targets: {TARGETS[name]})")
        print(f"load average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
        print(report(r), flush=True)
