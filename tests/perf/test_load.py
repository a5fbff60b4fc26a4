"""Load (issue 8): a real-time sweep against the emulator while 100 readers poll the API and
20 SSE listeners follow the events; loopback only, bounded in count (the 5-point sweep) and
time (bench_load.MAX_S). The same run as ``python -m bench load`` (its "stress" profile).

Asserted: no 5xx and no transport error, the sweep finished, zero events dropped per
listener (each listener's ids against the store's live event log: complete, in order, no
duplicate), the watchdog never tripped and the PLC saw the heartbeat in every sample, the
heartbeat arrived at the PLC throughout (~10/s, never a gap near the 500 ms watchdog). The rig
process runs apart from the API process, as `rig serve` runs it.
Printed (docs/reliability.md): p50/p99 latency, heartbeat gaps, the emulator's late cycles.
"""

from __future__ import annotations

import pytest

from bench.bench_load import READER_PAUSE_S, report, run_load

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def load(tmp_path_factory):
    r = run_load(tmp_path_factory.mktemp("load"), readers=100, listeners=20, pause_s=READER_PAUSE_S)
    print("\n" + report(r))
    return r


def test_sweep_finished_and_no_5xx(load):
    assert load["sweep_state"] == "done" and load["points_done"] == load["points_total"] == 5, load["sweep_reason"]
    assert load["n_errors"] == 0, load["errors"]
    assert load["requests"] >= 300  # the load really ran: 100 readers over the whole sweep
    assert all(code < 500 for code in load["codes"]), load["codes"]
    assert set(load["codes"]) <= {200, 304} and load["codes"].get(200, 0) > 0
    assert load["codes"].get(304, 0) > 0  # the readers send the ETag they hold, as a browser does
    assert {name: v["n"] > 0 for name, v in load["latency_ms"].items()} == {
        "sweep": True, "health": True, "list": True, "point": True, "all": True}


def test_no_event_dropped_by_any_listener(load):
    assert len(load["streams"]) == 20
    assert load["final_event_id"] is not None
    for k, s in enumerate(load["streams"]):
        assert s["error"] is None, (k, s["error"])
        assert s["end"], f"listener {k} did not see the sweep end"
        assert s["missing"] == [], f"listener {k} missed events {s['missing']}"
        assert s["duplicates"] == 0 and s["in_order"]
        # it got everything from its connection to the sweep's final event
        assert s["n"] == load["final_event_id"] - s["first_after"]


def test_heartbeat_and_plc_cycle_kept_time_under_load(load):
    hb, plc = load["heartbeats"], load["plc"]
    assert plc["error"] is None
    assert not plc["watchdog_ever"] and set(plc["faults_seen"]) <= {0, 1}  # none, or the e-stop the load pressed at its end
    assert plc["heartbeat_ok_always"] and plc["samples"] >= 10
    # delivered throughout: ~10 per second, and never a gap the watchdog (500 ms) could see
    assert hb["sent"] >= 8 * hb["window_s"] * 0.8
    assert 8.0 <= hb["rate_hz"] <= 10.5
    assert hb["max_gap_ms"] < 500  # the watchdog: a longer gap during a run would zero the outputs


def test_every_estop_press_was_answered_both_ways(load):
    # the rig process's own listener (POST /estop with the token: it was shared, the path is
    # right) and /api/estop; 200 after the PLC acknowledged the write, or 503 when the client
    # found both PLC links held past its lock wait on a starved machine (then the heartbeat
    # stops and the watchdog zeroes the outputs). Their times are printed, not asserted.
    assert len(load["listener_ms"]) == len(load["estop_ms"]) >= 5
    assert set(load["listener_codes"]) <= {200, 503} and set(load["estop_codes"]) <= {200, 503}
