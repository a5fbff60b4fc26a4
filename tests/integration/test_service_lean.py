"""Lean resources (issue 14): the sweep resource carries state, progress and the points' figures;
a point's curves are its own resource; ETag/If-None-Match gives 304; large bodies are gzipped.
Also issue 15.6 (progress of finished sweeps) and 15.11 (start right after an abort)."""

import json

import pytest

from tests.stack import rig_stack

SWEEP_2x2 = {"frequencies_hz": [20, 50], "commands_pct": [40, 100], "periods": 8, "label": "2x2"}
IDENTITY = {"Accept-Encoding": "identity"}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with rig_stack(tmp_path_factory.mktemp("lean")) as st:
        yield st


@pytest.fixture(scope="module")
def finished(stack):
    sid = stack.post("/api/sweeps", SWEEP_2x2).json()["id"]
    s = stack.wait_state(sid, {"done", "failed", "aborted"})
    assert s["state"] == "done", s["reason"]
    return s


@pytest.fixture(scope="module")
def big(stack, finished):
    """A 50-point sweep in the service's store, made of the real runs and metrics of ``finished``
    (so its figures and curves have the sizes the rig makes)."""
    store = stack.rig.store
    src = store.get_sweep(finished["id"])
    records = [(r["valves"], store.get_run_record(r["id"])) for p in src["points"] for r in p["runs"]]
    metrics = [p["metrics"] for p in src["points"]]
    sid = store.create_sweep("fifty", {"periods": 8}, {}, "test", {})
    grid = [(5.0 + f, c) for f in range(10) for c in (20.0, 40.0, 60.0, 80.0, 100.0)]
    pids = store.add_points(sid, grid)
    store.set_sweep_state(sid, "running")
    for k, pid in enumerate(pids):
        m = metrics[k % len(metrics)]
        store.set_point_state(pid, "running")
        for valves in ("single", "dual"):
            rec = next(r for v, r in records if v == valves)
            store.add_run(pid, valves, rec, f"p{k:02d}_{valves}.txt")
        for kind in ("measured", "simulated"):
            store.set_metrics(pid, kind, m[kind]["summary"], m[kind]["curves"])
        store.set_point_state(pid, "done")
    store.set_sweep_state(sid, "done")
    return sid


def test_a_50_point_sweep_resource_is_under_20_kb_and_has_figures_not_curves(stack, big):
    # with a diagnosis of the shape the fit makes: its per-point table stays out of the resource
    per_point = [{"frequency_hz": 5.0 + k, "command_pct": 20.0, **{f"amplitude_pct_single_{w}": 0.123456789 for w in ("before", "after")},
                  **{f"phase_deg_dual_{w}": 0.123456789 for w in ("before", "after")}} for k in range(50)]
    stack.rig.store.log_event(big, "diagnosis", {
        "cause": "valve_mismatch", "parameters": {"valve2_gain_ratio": 0.8}, "interval": {"valve2_gain_ratio": [0.79, 0.81]},
        "gain": {"error_reduction_pct": 90.0, "per_point": per_point}, "summary": "valve 2 gives 80 % of valve 1's flow",
        "parameter_info": {"valve2_gain_ratio": {"cause": "valve_mismatch", "symbol": "g2/g1", "unit": "-", "confidence": 0.95,
                                                 "at_search_bound": False}},
        "decision": {"rule": "the extension with the lowest validated error that cuts it by at least 30 %",
                     "baseline_within_accuracy": False, "baseline_max_amplitude_pct": 12.345678, "baseline_max_phase_deg": 3.4567,
                     "agreement_threshold": {"amplitude_pct": 0.5, "phase_deg": 0.5}, "min_validated_reduction_pct": 30.0,
                     "validation": "leave one frequency out (10 folds)",
                     "information_criterion": "AIC and BIC from the residual sum of squares (floored at the chain accuracy)",
                     "tie": None, "residual_units": "one unit = 0.5 % amplitude, 0.5° phase, 0.5 % of the fundamental for harmonics 2-3"},
        "signatures": {"runs": per_point * 2}})
    r = stack.http.get(f"/api/sweeps/{big}", headers=IDENTITY)
    assert r.status_code == 200
    assert len(r.content) < 20_000, len(r.content)
    print(f"50-point sweep resource: {len(r.content)} bytes")
    s = r.json()
    assert len(s["points"]) == 50 and s["progress"]["done"] == 50 and s["progress"]["total"] == 50
    p = s["points"][0]
    assert set(p["measured"]) == {"amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain"}
    assert all(isinstance(p["measured"][k], float) for k in p["measured"])
    assert s["diagnosis"]["gain"] == {"error_reduction_pct": 90.0} and "signatures" not in s["diagnosis"]
    full = stack.http.get(f"/api/sweeps/{big}/diagnosis").json()
    assert len(full["gain"]["per_point"]) == 50 and full["signatures"]


def test_the_point_resource_carries_the_stored_curves(stack, finished):
    sid = finished["id"]
    stored = stack.service.store.get_sweep(sid)["points"][1]["metrics"]
    r = stack.http.get(f"/api/sweeps/{sid}/points/1")
    assert r.status_code == 200
    d = r.json()
    assert d["index"] == 1 and d["sweep_id"] == sid and d["state"] == "done"
    for kind in ("measured", "simulated"):
        for key in ("bias_gain", "gain_s", "gain_d", "x_single_mm", "x_dual_mm", "t_s"):
            assert d[kind][key] == pytest.approx(stored[kind]["curves"][key], abs=0, rel=0), (kind, key)
        assert len(d[kind]["bias_gain"]) == 400
        assert d[kind]["peak_bias_gain"] == stored[kind]["summary"]["peak_bias_gain"]
    assert {x["valves"] for x in d["runs"]} == {"single", "dual"}
    assert stack.http.get(f"/api/sweeps/{sid}/points/99").status_code == 404
    assert stack.http.get("/api/sweeps/999999/points/0").status_code == 404
    assert stack.http.get(f"/api/sweeps/{sid}/points/-1").status_code == 422


@pytest.mark.parametrize("path", ["/api/sweeps/{sid}", "/api/sweeps/{sid}/points/0", "/api/sweeps", "/api/sweeps/{sid}/events"])
def test_a_repeated_get_is_304_and_a_stored_change_gives_a_new_etag(stack, finished, path):
    url = path.format(sid=finished["id"])
    first = stack.http.get(url)
    etag = first.headers["etag"]
    assert first.status_code == 200 and etag.startswith('"')
    again = stack.http.get(url, headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.content == b""
    assert stack.http.get(url, headers={"If-None-Match": '"something-else"'}).status_code == 200
    if "points" in url:
        return  # a finished point does not change
    store = stack.rig.store
    if url == "/api/sweeps":
        sid = store.create_sweep("etag probe", {}, {}, "test", {})
        store.set_sweep_state(sid, "aborted", "made by the test")
    else:  # a diagnosis is shown with the sweep and is one of its events
        store.log_event(finished["id"], "diagnosis", {"cause": "etag probe", "summary": "a stored change"})
    changed = stack.http.get(url, headers={"If-None-Match": etag})
    assert changed.status_code == 200 and changed.headers["etag"] != etag


def test_large_bodies_are_gzipped_and_the_event_stream_is_not(stack, finished):
    r = stack.http.get(f"/api/sweeps/{finished['id']}/points/0", headers={"Accept-Encoding": "gzip"})
    assert r.headers.get("content-encoding") == "gzip"
    assert r.json()["index"] == 0  # httpx decoded it
    plain = stack.http.get(f"/api/sweeps/{finished['id']}/points/0", headers=IDENTITY)
    assert "content-encoding" not in plain.headers
    assert r.content == plain.content  # the same body once decoded
    assert r.num_bytes_downloaded < len(plain.content) / 2  # ~400-sample curves compress well
    with stack.http.stream("GET", "/api/events", headers={"Accept-Encoding": "gzip"}) as resp:
        assert resp.headers["content-type"].startswith("text/event-stream")
        assert "content-encoding" not in resp.headers  # an SSE event must not wait in a compressor
        first = next(resp.iter_lines())
        assert first.startswith("retry:")


def test_finished_sweeps_show_their_progress_in_the_resource_as_in_the_list(stack, finished, big):
    """Issue 15.6: the resource said 0/0 for every finished sweep while the list said 25/25."""
    listed = {s["id"]: s["progress"] for s in stack.http.get("/api/sweeps").json()}
    for sid, total in ((finished["id"], 4), (big, 50)):
        p = stack.sweep(sid)["progress"]
        assert (p["done"], p["failed"], p["total"]) == (total, 0, total)
        assert listed[sid] == {"done": total, "failed": 0, "total": total}
        assert p["current"] is None and p["eta_s"] is None  # finished: nothing is being measured


def test_openapi_documents_the_responses(stack):
    spec = stack.http.get("/openapi.json").json()
    ok = spec["paths"]["/api/sweeps/{sweep_id}"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok["$ref"].endswith("/SweepView")
    states = spec["components"]["schemas"]["SweepState"]["enum"]
    assert set(states) == {"queued", "running", "paused", "done", "aborted", "interrupted", "failed"}
    assert "/api/sweeps/{sweep_id}/points/{index}" in spec["paths"]


def test_the_protocol_is_served_without_a_token_and_is_the_table(stack, finished):
    """Issue 28: the dashboard reads the states and what each event kind means from here."""
    from rig.protocol.states import catalogue
    from rig.protocol.events import event_catalogue, event_roles

    r = stack.http.get("/api/protocol")  # no Authorization header: a read like the other GETs
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["states"] == json.loads(json.dumps(catalogue()))
    assert body["events"]["kinds"] == event_catalogue()["kinds"] and body["events"]["roles"] == event_roles()
    assert body["states"]["sweep"]["live"] == ["queued", "running", "paused"]
    assert "interrupted" in body["states"]["sweep"]["terminal"]
    assert finished["state"] in body["states"]["sweep"]["terminal"]


def test_a_start_while_the_aborted_sweep_is_still_ending_says_so(tmp_path):
    """Issue 15.11: the 409 says the sweep is ending and when to retry. The sweep is held in its
    ending by holding the store (its end cannot be recorded), so the window is certain."""
    with rig_stack(tmp_path, time_scale=1.0) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [5], "commands_pct": [60], "periods": 8}).json()["id"]
        st.wait_state(sid, {"running"})
        with st.rig.store._lock:
            st.rig.runner.abort(sid)
            r = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6})
        assert r.status_code == 409
        detail = r.json()["detail"]
        assert f"sweep {sid} is ending" in detail and "retry in 1 s" in detail
        assert st.rig.runner.wait_ended(20)
        assert st.sweep(sid)["state"] == "aborted"
        assert st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [20], "periods": 6}).status_code == 202


def test_a_reconnecting_listener_is_told_what_was_replayed(stack, finished):
    """Issue 15.10 over HTTP: after Last-Event-ID the stream first says what it replays (and
    whether events are lost), then replays them with their ids."""
    last = stack.service.bus.last_id
    assert last >= 3
    with stack.http.stream("GET", "/api/events", headers={"Last-Event-ID": "1"}) as resp:
        lines = []
        for line in resp.iter_lines():
            lines.append(line)
            if line == f"id: {last}":
                break
    i = lines.index("event: resync")
    resync = json.loads(lines[i + 1].removeprefix("data: "))
    assert resync == {"after": 1, "replayed": last - 1, "last_id": last, "lost": None}
    assert [int(x[4:]) for x in lines if x.startswith("id: ")] == list(range(2, last + 1))
