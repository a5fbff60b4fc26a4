"""`rig commission` against the emulator: a healthy rig passes every stage, each wiring fault is found
at its stage and named in plain words, and the outputs are at 0 afterwards (issue 19)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rig.model import load_params
from rig.plc import interface as I
from rig.plc.commission import CommissionLimits, Commissioning
from rig.plc.commission_cli import parse_address
from rig.errors import ConfigError
from rig.sim.emulator import EmulatedPlc
from rig.store import NotFoundError, Store
from rig.store.commissioning import get_commissioning, latest_commissioning, list_commissioning, record_commissioning
from rig.sim.wiring import FAULTS, Wiring

pytestmark = pytest.mark.timeout(180)

# The stages' logic is under test here, not this machine's scheduling: a busy CI box once took 320 ms to
# show an e-stop. The rig's own limits are the defaults of CommissionLimits; the latency figures are
# measured by `python -m bench` and the limit checks themselves by the tests at the end of this file.
HARNESS_LIMITS = CommissionLimits(estop_write_s=5.0, estop_seen_s=5.0, estop_wait_s=5.0,
                                  watchdog_window_s=(0.0, I.WATCHDOG_TIMEOUT_S + 5.0), watchdog_wait_s=8.0,
                                  estop_budget_s=0.5)  # the emulator shares this interpreter (CI: one e-stop timed out at 40 ms)


def operator(emu, confirm):
    """The person at the rig: answers the prompts with ``confirm`` and opens and closes the e-stop chain
    when the chain stage asks for it."""
    def answer(prompt: str) -> bool:
        if prompt.startswith("OPEN the e-stop chain"):
            emu.estop_chain_open = True
        elif prompt.startswith("CLOSE the e-stop chain"):
            emu.estop_chain_open = False
        return confirm(prompt)
    return answer


def commission(tmp_path, wiring=None, effects=None, params=None, confirm=lambda prompt: True, limits=HARNESS_LIMITS,
               emulator_params=None):
    wiring = wiring if wiring is not None else Wiring()
    with EmulatedPlc(export_dir=tmp_path, time_scale=0.0, wiring=wiring, effects=effects or {},
                     params=emulator_params) as emu:
        report = Commissioning("127.0.0.1", emu.port, export_dir=tmp_path, confirm=operator(emu, confirm), limits=limits,
                               params=params if params is not None else load_params(overrides=effects or {})).run()
        st = emu.status() if wiring.db_sizes == {} else None
        return report, emu.outputs, st


def test_a_healthy_rig_passes_every_stage_with_its_figures(tmp_path):
    report, outputs, st = commission(tmp_path)
    assert report.passed, report.failure
    fig = {s.name: s.figures for s in report.stages}
    assert fig["connection"]["pdu_bytes"] == 240 and fig["connection"]["cpu_mode"] == "RUN"
    assert "CPU 314" in fig["connection"]["cpu_module"]
    assert fig["program"]["program_version"] == I.PROGRAM_VERSION and fig["program"]["magic"] == "0x45484553"
    lo, hi = fig["watchdog"]["window_s"]
    assert lo <= fig["watchdog"]["trip_after_heartbeat_stop_s"] <= hi and fig["watchdog"]["outputs_after"] == [0, 0]
    assert fig["estop"]["presses"] == 20 and fig["estop"]["limits_ms"] == {"write": 5000.0, "seen": 5000.0}
    assert 0 < fig["estop"]["write_ms"]["min"] <= fig["estop"]["write_ms"]["max"]
    for valve in ("valve 1 (channel 0)", "valve 2 (channel 1)"):
        assert fig["valves"]["gain_vs_model"][valve] == pytest.approx(1.0, abs=0.02)  # the emulator is the model
        assert abs(fig["valves"]["phase_vs_model_deg"][valve]) < 2.0
    assert any("channel mapping cannot be told" in n for n in _stage(report, "valves").notes)  # said, not claimed
    chain = fig["chain"]  # opening the chain dropped the enable; RESET was refused until it closed
    assert chain["enable_while_running"] is True and chain["enable_after"] is False
    assert chain["fault"] == I.FAULT_TEXT[I.Fault.ESTOP_CHAIN] and chain["reset_refused_while_open"] is True
    delay = fig["valves"]["chain_delay_vs_ideal_hold_ms"]  # the emulated rig has config's output stage, as the model
    assert delay["measured (valve 1)"] == pytest.approx(delay["configured output stage"], abs=0.1)
    ends = fig["homing"]  # the emulator's limit switches sit at 45 mm; the model is the emulator's
    assert ends["+ end stop at mm (model travel)"] == pytest.approx(45.0, abs=1.0)
    assert ends["- end stop at mm (model travel)"] == pytest.approx(-45.0, abs=1.0)
    assert ends["+ end stop after s"] > 1.0 and ends["- end stop after s"] > 1.0
    assert outputs == (0, 0) and st.state.name in ("IDLE", "DONE")
    data = json.loads(report.to_json())
    assert data["passed"] is True and [s["name"] for s in data["stages"]] == [s.name for s in report.stages]
    assert "PASSED" in report.to_html()


def _stage(report, name):
    return next(s for s in report.stages if s.name == name)


@pytest.mark.parametrize("fault,stage,words", [
    ("other_pdu", "connection", "PDU of 480 bytes"),
    ("db101_missing", "program", "DB101 (waveform DB) is missing"),
    ("db100_wrong_size", "program", "DB100 (control DB) is longer than the 32 bytes"),
    ("other_version", "program", f"program version {I.PROGRAM_VERSION + 1}"),
    ("dead_heartbeat", "watchdog", "has not seen the host's heartbeat"),
    ("chain_jumpered", "chain", "did not see the e-stop chain open"),
    ("valve2_inverted", "valves", "valve 2 is inverted"),
    ("sensor_inverted", "valves", "accelerometer is inverted"),
    ("sensor_misscaled", "valves", "sensitivity is 1.5 times"),
])
def test_each_wiring_fault_is_found_at_its_stage_and_named(tmp_path, monkeypatch, fault, stage, words):
    import rig.plc.commission as C

    monkeypatch.setattr(C, "CHAIN_WAIT_S", 3.0)  # a bridged chain input is never seen open: do not wait 30 s
    report, outputs, st = commission(tmp_path, FAULTS[fault])
    failed = report.failure
    assert failed is not None and failed.name == stage, (failed, fault)
    assert words in failed.reason, failed.reason
    later = report.stages[[s.name for s in report.stages].index(stage) + 1:]
    assert all(s.passed is None for s in later)  # it stopped at the first failure
    assert outputs == (0, 0)
    if st is not None:
        assert st.outputs_zero


def test_swapped_channels_are_found_when_the_model_tells_the_valves_apart(tmp_path):
    effects = {"valve2_gain_ratio": 0.7}  # the rig's valve 2 is known (in its model) to be weaker
    report, outputs, _ = commission(tmp_path, FAULTS["swapped_channels"], effects=effects)
    assert report.failure is not None and report.failure.name == "valves"
    assert "channels are swapped" in report.failure.reason and outputs == (0, 0)
    healthy, _, _ = commission(tmp_path / "healthy", effects=effects)
    assert healthy.passed, healthy.failure
    assert _stage(healthy, "valves").figures["channel_mapping"] == "as wired: channel 0 drives valve 1"


def test_swapped_channels_with_identical_valves_are_not_claimed_either_way(tmp_path):
    """With g2 = 1 every response is symmetric in the two valves: the report must say it cannot tell."""
    report, outputs, _ = commission(tmp_path, FAULTS["swapped_channels"])
    valves = next(s for s in report.stages if s.name == "valves")
    assert valves.passed is True and valves.figures["channel_mapping"] == "not determined (identical valves in the model)"
    assert any("Confirm by hand that channel 0 (PQW256) drives valve 1" in n for n in valves.notes)
    assert outputs == (0, 0)


def _homing_stage(tmp_path, **emulator):
    from rig.plc.commission import TITLES, StageResult, StageFailed

    with EmulatedPlc(export_dir=tmp_path, time_scale=0.0, **emulator) as emu:
        com = Commissioning("127.0.0.1", emu.port, export_dir=tmp_path, confirm=lambda prompt: True,
                            params=load_params(overrides=emulator.get("effects", {})))
        result = StageResult("homing", TITLES["homing"], None)
        try:
            com._stage_homing(result)
            result.passed = True
        except StageFailed as err:
            result.passed, result.reason = False, str(err)
        finally:
            com.client.close()
        return result, emu.outputs, emu.stepper.state[0]


def test_the_end_stop_stage_drives_into_both_switches_and_homes_from_each_on_the_transducer(tmp_path):
    result, outputs, x = _homing_stage(tmp_path, homing_physics=True)
    assert result.passed, result.reason
    fig = result.figures
    for end in ("+", "-"):  # homing really ran from the switch: far longer than its 100-cycle minimum
        assert fig[f"homing from {end} end s"] > 1.0, fig
        assert abs(fig[f"{end} end stop at mm (model travel)"]) == pytest.approx(45.0, abs=1.0)
    assert abs(x) < 0.5e-3 and outputs == (0, 0)  # centred at the end, within 0.5 mm


def test_a_limit_switch_inside_the_homing_escape_position_is_named(tmp_path):
    result, outputs, _ = _homing_stage(tmp_path, limit_switch_m=0.030)
    assert result.passed is False and "+ limit switch opened after" in result.reason
    assert "about 30" in result.reason and "move the switch outward" in result.reason and outputs == (0, 0)


def test_a_declined_moving_stage_stops_before_anything_moves(tmp_path):
    report, outputs, st = commission(tmp_path, confirm=lambda prompt: False)
    assert [s.passed for s in report.stages[:3]] == [True, True, False]
    assert "declined" in report.stages[2].reason and st.run_id == 0 and outputs == (0, 0)


def test_a_foreign_s7_server_is_refused_without_a_write(tmp_path):
    from tests.integration.test_plc_identify import foreign_server

    with foreign_server("foreign") as srv:
        report = Commissioning("127.0.0.1", srv.port, export_dir=tmp_path, confirm=lambda p: True).run()
        dump = srv.dump()
    assert report.failure.name in ("connection", "program")
    assert "DB100" in report.failure.reason or "PDU" in report.failure.reason
    assert dump["writes"] == []


@pytest.mark.parametrize("layout,stage,words", [
    ("foreign", "connection", "PDU of 480 bytes"),  # the server of issue 19, as python-snap7 2.x serves it
    ("right", "connection", "PDU of 480 bytes"),  # our DB layout and signature, the native PDU
    # everything a read can check copied, a CPU 314's PDU included: only the dead cycle counter tells
    ("mimic", "program", "the cycle counter in DB102 (byte 8) stayed at 0"),
])
def test_rig_commission_refuses_a_native_snap7_server_and_writes_nothing(tmp_path, layout, stage, words):
    from tests.integration.test_plc_identify import foreign_server

    rig = Path(sys.executable).with_name("rig")
    with foreign_server(layout) as srv:
        before = srv.dump()
        out = subprocess.run([str(rig), "commission", "--plc", f"127.0.0.1:{srv.port}", "--json", "--yes",
                              "--export-dir", str(tmp_path), "--database", str(tmp_path / "rig.db")],
                             capture_output=True, text=True, timeout=120)
        after = srv.dump()
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    data = json.loads(out.stdout)
    failed = [s for s in data["stages"] if s["passed"] is False]
    assert [s["name"] for s in failed] == [stage] and words in failed[0]["reason"], failed
    assert all(s["passed"] is None for s in data["stages"][[s["name"] for s in data["stages"]].index(stage) + 1:])
    assert after["writes"] == [] and after["events"] > before["events"]  # it read, and wrote nothing
    assert after["dbs"] == before["dbs"]


def test_rig_commission_command(tmp_path):
    rig = Path(sys.executable).with_name("rig")
    with EmulatedPlc(export_dir=tmp_path, time_scale=0.0, wiring=FAULTS["other_version"]) as emu:
        out = subprocess.run([str(rig), "commission", "--plc", f"127.0.0.1:{emu.port}", "--json", "--yes",
                              "--report", str(tmp_path / "rec.html"), "--database", str(tmp_path / "rig.db")],
                             capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    data = json.loads(out.stdout)
    assert data["passed"] is False and f"version {I.PROGRAM_VERSION + 1}" in data["stages"][1]["reason"]
    assert (tmp_path / "rec.html").exists() and json.loads((tmp_path / "rec.json").read_text()) == data
    with Store(tmp_path / "rig.db", readonly=True) as store:  # a failed commissioning is a record too
        (rec,) = list_commissioning(store)
        assert rec["passed"] is False and rec["failed_stage"] == "program" and rec["model_version"] == 0
        assert get_commissioning(store, rec["id"])["report"] == data
    # a store that cannot keep the record: the report is still out, and exit code 3 says it was not stored
    (tmp_path / "ro").mkdir()
    with EmulatedPlc(export_dir=tmp_path, time_scale=0.0, wiring=FAULTS["other_version"]) as emu:
        lost = subprocess.run([str(rig), "commission", "--plc", f"127.0.0.1:{emu.port}", "--json", "--yes",
                               "--database", str(tmp_path / "ro")], capture_output=True, text=True, timeout=120)
    assert lost.returncode == 3 and "NOT stored" in lost.stderr and "Traceback" not in lost.stderr, lost.stderr
    assert json.loads(lost.stdout)["passed"] is False
    bad = subprocess.run([str(rig), "commission", "--plc", "host:notaport"], capture_output=True, text=True)
    assert bad.returncode == 2 and "HOST:PORT" in bad.stderr and "Traceback" not in bad.stderr
    for bad in ("h:99999", "h:8\u00b2", "h:\u0661\u0660\u0662", "h:" + "1" * 5000):  # unicode digits are not a port
        with pytest.raises(ConfigError, match="HOST:PORT"):
            parse_address(bad)


def test_the_rig_limits_are_the_defaults():
    lim = CommissionLimits()
    assert (lim.estop_write_s, lim.estop_seen_s) == (0.050, 0.100)
    lo, hi = lim.watchdog_window_s
    assert lo < I.WATCHDOG_TIMEOUT_S < hi < I.WATCHDOG_TIMEOUT_S + 0.5
    with pytest.raises(ValueError, match="watchdog window ordered"):
        CommissionLimits(watchdog_window_s=(1.0, 0.5))


def test_an_e_stop_slower_than_its_limit_fails_the_stage_and_says_by_how_much(tmp_path):
    # no wall-clock race: a limit no e-stop can meet (1 ns) must fail, with the figure in the reason
    tight = CommissionLimits(estop_write_s=5.0, estop_seen_s=1e-9, watchdog_window_s=HARNESS_LIMITS.watchdog_window_s,
                             watchdog_wait_s=8.0, estop_wait_s=5.0)
    report, outputs, _ = commission(tmp_path, limits=tight)
    assert report.failure is not None and report.failure.name == "estop"
    assert "to show in the status (limit 1e-06 ms)" in report.failure.reason and outputs == (0, 0)


def test_a_watchdog_outside_its_window_fails_the_stage(tmp_path):
    early = CommissionLimits(estop_write_s=5.0, estop_seen_s=5.0, estop_wait_s=5.0,
                             watchdog_window_s=(I.WATCHDOG_TIMEOUT_S + 10.0, I.WATCHDOG_TIMEOUT_S + 11.0), watchdog_wait_s=8.0)
    report, outputs, _ = commission(tmp_path, limits=early)
    assert report.failure is not None and report.failure.name == "watchdog"
    assert "outside" in report.failure.reason and outputs == (0, 0)


def test_a_commissioning_record_is_what_later_sweeps_refer_to(tmp_path):
    report, _, _ = commission(tmp_path)
    with Store(tmp_path / "rig.db") as store:
        assert latest_commissioning(store)["id"] is None
        first = record_commissioning(store, json.loads(report.to_json()), "test")
        failed = dict(json.loads(report.to_json()), passed=False)
        failed["stages"] = [dict(s, passed=False) if s["name"] == "estop" else s for s in failed["stages"]]
        second = record_commissioning(store, failed, "test")
        ref = latest_commissioning(store)
        assert (ref["id"], ref["passed"], ref["failed_stage"], ref["model_version"]) == (second, False, "estop", 0)
        assert get_commissioning(store, first)["report"]["passed"] is True
        with pytest.raises(NotFoundError, match="no commissioning record 99"):
            get_commissioning(store, 99)
        with pytest.raises(ValueError, match="needs 'stages'"):
            record_commissioning(store, {"plc": "x", "started": "t", "passed": True}, "test")
        with pytest.raises(ValueError, match="model version"):
            record_commissioning(store, json.loads(report.to_json()), "test", model_version=-1)
        assert [r["id"] for r in list_commissioning(store)] == [second, first]


def test_a_rig_whose_output_stage_differs_from_the_config_fails_the_valve_stage(tmp_path, monkeypatch):
    """The emulated rig has a module with a true simultaneous hold; the config says 2 x 0.8 ms."""
    import rig.plc.commission as C

    monkeypatch.setattr(C, "CHAIN_WAIT_S", 5.0)
    ideal = load_params(overrides={"output_conversion_time": 0.0})
    report, outputs, _ = commission(tmp_path, emulator_params=ideal,
                                    params=load_params(overrides={"output_conversion_time": 0.0008, "output_channels": 2}))
    assert report.failure is not None and report.failure.name == "valves", report.failure
    assert "slower than the ideal 1 ms hold" in report.failure.reason and "output_conversion_time" in report.failure.reason
    delay = report.failure.figures["chain_delay_vs_ideal_hold_ms"]
    assert abs(delay["measured (valve 1)"]) < 0.1 and delay["configured output stage"] == pytest.approx(0.8, abs=0.15)
    assert outputs == (0, 0)
