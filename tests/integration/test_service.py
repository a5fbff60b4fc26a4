"""The sweep service over real TCP, real SQLite and the emulator (issue 5)."""

import io
import os
import signal
import subprocess
import sys
import threading
import time
import zipfile

import httpx
import pytest

from rig.sim.testing import wait_until
from rig.store import Store
from rig.vibxpert.sweep_folder import point_reports, read_sweep
from tests.presence import PresenceKeeper
from tests.stack import TOKEN, free_port, rig_stack

SWEEP_2x2 = {"frequencies_hz": [20, 50], "commands_pct": [40, 100], "periods": 8, "label": "2x2"}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with rig_stack(tmp_path_factory.mktemp("stack")) as st:
        yield st


@pytest.fixture(scope="module")
def finished(stack):
    r = stack.post("/api/sweeps", SWEEP_2x2)
    assert r.status_code == 202, r.text
    sid = r.json()["id"]
    return stack.wait_state(sid, {"done", "failed", "aborted"})


def test_health_reports_plc_and_export_folder(stack):
    h = stack.http.get("/api/health").json()
    assert h["version"]
    assert h["plc"]["connected"] and h["plc"]["mode"] == "RUN" and h["plc"]["pdu"] == 240
    assert h["rig_process"]["answered"] is True  # the fields come from the rig process, not a fallback
    assert h["export_folder"]["exists"] and h["export_folder"]["path"] == str(stack.exports)


def test_sweep_runs_to_done_with_measured_and_simulated(finished):
    s = finished
    assert s["state"] == "done", s["reason"]
    assert s["progress"]["done"] == 4 and s["progress"]["total"] == 4
    assert [(p["frequency_hz"], p["command_pct"]) for p in s["points"]] == [(20, 40), (20, 100), (50, 40), (50, 100)]
    for p in s["points"]:
        assert p["state"] == "done"
        assert set(p["runs"]) == {"single", "dual"}
        for kind in ("measured", "simulated"):
            m = p[kind]
            for key in ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain"):
                assert isinstance(m[key], float)
            assert "bias_gain" not in m  # the curves are the point's own resource (tests/integration/test_service_lean.py)
        # No hidden effect: the rig is the model, so measured and simulated agree.
        assert abs(p["measured"]["peak_bias_gain"] - p["simulated"]["peak_bias_gain"]) < 0.01
        assert p["measured"]["amp_dual_mm"] == pytest.approx(p["simulated"]["amp_dual_mm"], rel=2e-3)
    assert s["plc_identity"]["pdu"] == 240 and s["software_version"]
    # this stack's store holds no commissioning record: the sweep says so rather than implying a checked rig
    assert s["plc_identity"]["commissioning"]["id"] is None and "rig commission" in s["plc_identity"]["commissioning"]["note"]


def test_store_holds_raw_samples_and_events(stack, finished):
    store = Store(stack.settings.service.database)
    try:
        runs = store.sweep_runs(finished["id"])
        assert len(runs) == 8
        assert all(r.record.values.size > 4000 and r.record.sample_rate_hz == 25600 for r in runs)
        kinds = [e["kind"] for e in store.events(finished["id"])]
        assert kinds.count("point_state") >= 8 and "sweep_state" in kinds
    finally:
        store.close()


def test_export_zip_is_a_sweep_folder_that_reads_back(stack, finished, tmp_path):
    r = stack.http.get(f"/api/sweeps/{finished['id']}/export")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(r.content)) as z:
        z.extractall(tmp_path)
    folder = next(tmp_path.iterdir())
    reports = point_reports(read_sweep(folder))
    assert len(reports) == 4 and all(rp.complete for rp in reports)
    by = {(p["frequency_hz"], p["command_pct"]): p for p in finished["points"]}
    for rp in reports:
        stored = by[(rp.frequency_hz, rp.command_pct)]["measured"]
        assert rp.metrics.peak_bias_gain == pytest.approx(stored["peak_bias_gain"], abs=1e-9)


def test_events_stream_delivers_progress_and_points(stack):
    got, ready = [], threading.Event()

    def listen():
        with httpx.Client(base_url=stack.url, timeout=60) as c, c.stream("GET", "/api/events") as resp:
            ready.set()
            for line in resp.iter_lines():
                if line.startswith("event: "):
                    got.append(line[7:])
                if "sweep_state" in got and got.count("point_done") >= 1 and any(
                    g == "sweep_state" for g in got[got.index("point_done"):]
                ):
                    return

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    assert ready.wait(10)
    time.sleep(0.2)
    r = stack.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [60], "periods": 6})
    assert r.status_code == 202, r.text
    stack.wait_state(r.json()["id"], {"done"})
    t.join(30)
    assert "sweep_created" in got and "point_started" in got and "run_done" in got and "point_done" in got


def test_auth_is_required_and_checked(stack):
    assert stack.post("/api/sweeps", SWEEP_2x2, auth=False).status_code == 401
    r = stack.http.post("/api/sweeps", json=SWEEP_2x2, headers={"Authorization": "Bearer wrong-token-xyz"})
    assert r.status_code == 401 and "wrong" in r.json()["detail"]
    assert stack.http.post("/api/sweeps/1/abort").status_code == 401


@pytest.mark.parametrize(
    "body,needle",
    [
        ({"frequencies_hz": [7.3], "commands_pct": [50]}, "nearest that work: 7.2 Hz or 7.5 Hz"),
        ({"frequencies_hz": [20], "commands_pct": [150]}, "commands_pct[0] = 150 % is outside 0–100 %"),
        ({"frequencies_hz": [], "commands_pct": [50]}, "frequencies_hz"),
        ({"frequencies_hz": [20], "commands_pct": [50], "periods": 3}, "periods"),
        ({"frequencies_hz": [20], "commands_pct": [50], "bogus": 1}, "bogus"),
        ({"frequencies_hz": ["x"], "commands_pct": [50]}, "frequencies_hz"),
    ],
)
def test_bad_input_is_422_with_a_message(stack, body, needle):
    r = stack.post("/api/sweeps", body)
    assert r.status_code == 422
    assert needle in r.json()["detail"]


def test_unknown_sweep_is_404(stack):
    r = stack.http.get("/api/sweeps/999999")
    assert r.status_code == 404 and "no sweep 999999" in r.json()["detail"]


def test_oversized_body_is_refused(stack):
    r = stack.post("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [50], "label": "x" * 100_000})
    assert r.status_code == 413


def test_second_sweep_while_running_is_409_and_abort_keeps_finished_points(tmp_path):
    with rig_stack(tmp_path, time_scale=0.25) as st:  # 4x real time: slow enough to abort mid-sweep
        r = st.post("/api/sweeps", {"frequencies_hz": [50, 40, 30, 20], "commands_pct": [60], "periods": 8})
        sid = r.json()["id"]
        r2 = st.post("/api/sweeps", SWEEP_2x2)
        assert r2.status_code == 409 and "still running" in r2.json()["detail"]
        st.wait_points_done(sid, 1)
        r = st.post(f"/api/sweeps/{sid}/abort")
        # issue 15.11: the answer comes when the sweep has ended, so a start right after it works
        assert r.status_code == 200 and r.json()["ended"] is True and r.json()["state"] == "aborted", r.text
        s = st.sweep(sid)
        assert s["state"] == "aborted" and "operator" in s["reason"]
        done = [p for p in s["points"] if p["state"] == "done"]
        assert 1 <= len(done) < 4
        assert all(p["measured"] and p["simulated"] for p in done)
        assert st.emulator.outputs == (0, 0)
        # The rig is usable again at once: no "still running" right after the abort returned.
        r3 = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6})
        assert r3.status_code == 202, r3.text
        assert st.wait_state(r3.json()["id"], {"done", "failed"})["state"] == "done"


def test_pause_takes_effect_at_a_point_boundary(tmp_path):
    with rig_stack(tmp_path, time_scale=0.25) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 40, 30], "commands_pct": [60], "periods": 8}).json()["id"]
        assert st.post(f"/api/sweeps/{sid}/pause").status_code == 200
        s = st.wait_state(sid, {"paused"})
        n_done = sum(p["state"] == "done" for p in s["points"])
        time.sleep(1.0)
        assert sum(p["state"] == "done" for p in st.sweep(sid)["points"]) == n_done  # nothing moves while paused
        assert st.post(f"/api/sweeps/{sid}/resume").status_code == 200
        assert st.wait_state(sid, {"done"})["progress"]["done"] == 3


@pytest.mark.serial  # wall-clock bounds (e-stop, watchdog): decided alone, not under the suite's own load
def test_estop_needs_no_token_and_zeroes_outputs(tmp_path):
    with rig_stack(tmp_path, time_scale=1.0) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [100], "periods": 8}).json()["id"]
        deadline = time.monotonic() + 20
        while st.emulator.outputs == (0, 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert st.emulator.outputs != (0, 0), "the run never started"
        r = st.http.post("/api/estop")  # no Authorization header
        assert r.status_code == 200 and r.json()["aborted_sweep"] == sid
        # The e-stop word is written when the call returns; the PLC zeroes the
        # outputs in the cycle that reads it, within 2 cycles.
        st.emulator.wait_cycles(2)
        assert st.emulator.outputs == (0, 0)
        s = st.wait_state(sid, {"aborted"})
        assert s["reason"] == "e-stop"
        h = st.http.get("/api/health").json()
        assert h["plc"]["estop_active"] or h["plc"]["state"] == "fault"
        assert st.post("/api/reset").status_code == 200


def test_hidden_effect_shows_as_a_clear_difference(tmp_path):
    with rig_stack(tmp_path, effects={"junction_loss": 0.8}) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [20], "commands_pct": [100], "periods": 8}).json()["id"]
        p = st.wait_state(sid, {"done"})["points"][0]
        meas, sim = p["measured"], p["simulated"]
        single_ratio = meas["amp_single_mm"] / sim["amp_single_mm"]
        dual_ratio = meas["amp_dual_mm"] / sim["amp_dual_mm"]
        # The tee loss acts on one feeding valve too, but more where two streams merge.
        assert single_ratio < 0.99 and dual_ratio < single_ratio - 0.02
        assert abs(meas["peak_bias_gain"] - sim["peak_bias_gain"]) > 0.02


def test_kill_and_restart_shows_interrupted_with_no_point_lost(tmp_path):
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=0.3).start()
    port = free_port()
    db = tmp_path / "rig.db"
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--port", str(port), "--estop-port", str(free_port()), "--db", str(db),
           "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"]
    env = {**os.environ, "RIG_API_TOKEN": TOKEN}
    auth = {"Authorization": f"Bearer {TOKEN}"}
    url = f"http://127.0.0.1:{port}"

    def start():
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                    return proc
            except httpx.HTTPError:
                time.sleep(0.1)
        proc.kill()
        raise AssertionError("rig serve did not come up")

    proc = start()
    keeper = PresenceKeeper.for_service(url, TOKEN)  # an attended sweep: the operator is here throughout
    try:
        sid = httpx.post(f"{url}/api/sweeps", json={"frequencies_hz": [50, 40, 30, 20, 10], "commands_pct": [60]},
                         headers=auth, timeout=10).json()["id"]
        deadline = time.monotonic() + 180  # a bound for a busy machine, not a speed (two points take ~10 s)
        while time.monotonic() < deadline:
            s = httpx.get(f"{url}/api/sweeps/{sid}", timeout=5).json()
            if sum(p["state"] == "done" for p in s["points"]) >= 2 or s["state"] in ("done", "failed", "aborted"):
                break
            time.sleep(0.05)
        before = {p["index"]: p for p in s["points"] if p["state"] == "done"}
        assert len(before) >= 2 and s["state"] == "running", (s["state"], s.get("reason"), [p["state"] for p in s["points"]])
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        # The heartbeat stopped with the process: the PLC's watchdog zeroes the outputs.
        deadline = time.monotonic() + 3
        while emu.outputs != (0, 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.outputs == (0, 0)
        proc = start()
        s = httpx.get(f"{url}/api/sweeps/{sid}", timeout=5).json()
        assert s["state"] == "interrupted"
        after = {p["index"]: p for p in s["points"] if p["state"] == "done"}
        assert set(before) <= set(after)
        for i, p in before.items():
            assert after[i]["measured"] == p["measured"] and after[i]["simulated"] == p["simulated"]
        assert Store(db).integrity_check(samples=True)
    finally:
        keeper.stop()
        proc.kill()
        proc.wait(10)
        emu.stop()


def test_simulation_is_ready_before_the_measurement_ends(tmp_path):
    """At real time the model's three runs of a point finish in a spawned process while the rig measures."""
    with rig_stack(tmp_path, time_scale=1.0) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50, 20], "commands_pct": [100], "periods": 8}).json()["id"]
        st.wait_state(sid, {"done"})

        def done_events():
            return [e.data for e in st.service.bus.since(0) if e.kind == "point_done" and e.data["sweep_id"] == sid]

        # the API side's bus follows the store's event log (rig.sweep.events.StoreTail): it may be a poll behind
        wait_until(lambda: len(done_events()) >= 2, 10.0, what="both point_done events on the API side")
        done = done_events()
        assert len(done) == 2
        for d in done:
            assert d["simulation_lead_s"] > 0, d
