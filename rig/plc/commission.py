"""``rig commission``: first contact with a real rig, stage by stage, with the least motion possible.

Stages (docs/commissioning.md says what each proves):

1. connection - rack/slot, negotiated PDU, CPU identity (SZL), RUN mode; reads only;
2. program    - DB100/101/102 sizes, the program signature and a cycle counter that advances
                (``rig.plc.identify``); reads only;
3. watchdog   - a zero table is started (homing centres the piston), the heartbeat is stopped:
                the PLC must trip within its window with the outputs at 0;
4. e-stop     - 20 presses from IDLE: request -> acknowledged write, and -> the status showing
                the e-stop active (the cycle that zeroes the outputs);
   chain      - a zero-table run (the valve enable Q4.2 on), then the operator opens the hardwired
                e-stop chain: the PLC must see it (I0.2), fault, drop the enable and refuse RESET
                until the chain is closed again;
5. valves     - a 5 % sine on valve 1 alone, then on valve 2 alone, measured through the
                VIBXPERT export: polarity, channel mapping, flow gain and the sensor against the model;
                valve 1's chain delay against the model with the ideal hold, compared with the
                configured SM332 output stage (output_conversion_time, output_channels);
6. homing     - valve 1 at 1 V into each end stop: the limit switch must open (fault 'end stop',
                outputs 0) where the model's travel says the piston is beyond the homing escape
                position; then homing from that end stop must leave the switch and centre the piston.

It stops at the first failure with a reason and the outputs at 0 (e-stop). A stage that can move
the piston asks ``confirm`` first. The figures go into a ``CommissionReport`` (JSON and HTML).
"""

from __future__ import annotations

import html
import json
import statistics
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import snap7

from rig.model import RigParams, command_table, expand_table, load_params
from rig.model.simulate import simulate_counts, trajectory_harmonics
from rig.plc import identify
from rig.plc import interface as I
from rig.plc.client import PlcClient
from rig.errors import SimulationError
from rig.plc.errors import PlcError, PlcFault
from rig.plc.interface import CpuMode, Fault, State

VALVE_TEST_HZ = 20.0
VALVE_TEST_PCT = 5.0  # at most 5 % command
VALVE_TEST_PERIODS = 8
GAIN_TOLERANCE = 0.20  # flow gain and sensor sensitivity against the model: +-20 %
PHASE_LIMIT_DEG = 90.0  # beyond this a response is called inverted
ESTOP_PRESSES = 20
CHAIN_WAIT_S = 30.0  # the operator has this long to open (and to close) the e-stop chain
DELAY_TOLERANCE_S = 0.4e-3  # valve 1's chain delay may differ this much from the configured output stage's
ESTOP_WRITE_LIMIT_S = 0.050
ESTOP_SEEN_LIMIT_S = 0.100
ENDSTOP_DRIVE_COUNTS = I.HOMING_CLAMP_COUNTS  # 1 V on valve 1 into each end stop, the most homing itself gives
ENDSTOP_PROBE_S = 2.0  # the model's travel is extrapolated from this much of the drive
ENDSTOP_TIME_FACTOR, ENDSTOP_MARGIN_S = 2.0, 5.0  # the drive lasts at most 2 x the model's time to the end + 5 s
WATCHDOG_WINDOW_S = (I.WATCHDOG_TIMEOUT_S - I.HEARTBEAT_PERIOD_S - 0.1,  # the last beat is up to ~100 ms before the stop
                     I.WATCHDOG_TIMEOUT_S + I.HEARTBEAT_PERIOD_S + I.TICK_RESOLUTION_MS * 1e-3 + 0.2)



@dataclass(frozen=True)
class CommissionLimits:
    """The real-time limits the commissioning checks. The defaults are the rig's; a test harness on a
    shared machine passes its own (wall-clock latency of a busy CI box says nothing about the rig)."""

    estop_write_s: float = ESTOP_WRITE_LIMIT_S
    estop_seen_s: float = ESTOP_SEEN_LIMIT_S
    estop_wait_s: float = 1.0  # how long to wait for an e-stop to show before calling it missing
    watchdog_window_s: tuple[float, float] = WATCHDOG_WINDOW_S
    watchdog_wait_s: float = 2.0  # how long to wait for the watchdog to trip before calling it dead
    # the PLC client's socket budget for an e-stop write ([plc] estop_budget_s, PlcClient's default):
    # past it the link is taken for lost. A harness whose emulator shares the test's interpreter
    # passes more, as the service's test stack does (tests/stack.py)
    estop_budget_s: float = 0.040

    def __post_init__(self) -> None:
        lo, hi = self.watchdog_window_s
        if not (0 < self.estop_write_s and 0 < self.estop_seen_s and 0 < self.estop_wait_s and 0 <= lo <= hi
                and 0 < self.watchdog_wait_s and 0 < self.estop_budget_s):
            raise ValueError(f"commissioning limits must be positive and the watchdog window ordered: {self}")


MOVES = {"watchdog", "chain", "valves", "homing"}
TITLES = {
    "connection": "Connection: rack/slot, PDU, CPU identity, RUN mode",
    "program": "Program: DB sizes and program signature",
    "watchdog": "Watchdog: heartbeat stopped, the PLC trips and zeroes the outputs",
    "estop": f"E-stop: latency over {ESTOP_PRESSES} presses",
    "chain": "E-stop chain: opening it faults the PLC and drops the valve enable",
    "valves": "Each valve alone: polarity, channel mapping, flow gain, sensor",
    "homing": "End stops and homing on the position transducer",
}
STAGES = list(TITLES)


class StageFailed(Exception):
    pass


@dataclass
class StageResult:
    name: str
    title: str
    passed: bool | None  # None: not run (an earlier stage failed, or declined)
    reason: str = ""
    figures: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass
class CommissionReport:
    plc: str
    started: str
    model: str
    stages: list[StageResult]

    @property
    def passed(self) -> bool:
        return all(s.passed for s in self.stages)

    @property
    def failure(self) -> StageResult | None:
        return next((s for s in self.stages if s.passed is False), None)

    def to_dict(self) -> dict:
        return {"plc": self.plc, "started": self.started, "model": self.model, "passed": self.passed,
                "stages": [asdict(s) for s in self.stages]}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, default=float)

    def to_html(self) -> str:
        """The report in the diagnosis report's style: a verdict, then a table of the stages, each
        with its figures rounded and with their units (rig.plc.commission_figures)."""
        from rig.plc.commission_figures import figures_html
        from rig.report_style import CSS

        e = html.escape
        rows = []
        for s in self.stages:
            verdict = {True: "PASS", False: "FAIL", None: "not run"}[s.passed]
            notes = "".join(f"<p><small>note: {e(n)}</small></p>" for n in s.notes)
            reason = f"<p>{e(s.reason)}</p>" if s.reason else ""
            rows.append(f"<tr class='{verdict.split()[0].lower()}'><td>{e(s.title)}</td><td>{verdict}</td>"
                        f"<td>{reason}{figures_html(s.figures)}{notes}</td></tr>")
        overall = "PASSED" if self.passed else "FAILED"
        return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>EHES rig commissioning</title>"
                f"<style>{CSS}td{{vertical-align:top}} tr.pass > td:nth-child(2){{color:green}} td p{{text-align:left}} "
                "tr.fail > td:nth-child(2){color:#b00;font-weight:bold} table.figures td{text-align:left}</style></head><body>"
                f"<h1>EHES rig commissioning</h1><p><small>PLC {e(self.plc)} · started {e(self.started)} · "
                f"model {e(self.model)}</small></p><p class='verdict'>Commissioning <b>{overall}</b></p>"
                "<table><tr><th>stage</th><th>result</th><th>figures</th></tr>"
                + "".join(rows) + "</table></body></html>")


def _wrap_deg(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0


class Commissioning:
    def __init__(self, host: str, port: int = I.DEFAULT_PORT, *, rack: int = I.RACK, slot: int = I.SLOT,
                 export_dir: str | Path | None = None, confirm: Callable[[str], bool] = lambda prompt: False,
                 params: RigParams | None = None, export_timeout_s: float = 30.0, log: Callable[[str], None] = lambda s: None,
                 limits: CommissionLimits = CommissionLimits()):
        self.limits = limits
        self.host, self.port, self.rack, self.slot = host, int(port), int(rack), int(slot)
        self.export_dir = Path(export_dir) if export_dir is not None else None
        self.confirm = confirm
        self.params = params if params is not None else load_params()
        self.export_timeout_s = export_timeout_s
        self.log = log
        self.client: PlcClient | None = None

    # ------------------------------------------------------------------ driver
    def run(self) -> CommissionReport:
        report = CommissionReport(f"{self.host}:{self.port} (rack {self.rack}, slot {self.slot})",
                                  datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                  "baseline (model version 0)", [StageResult(n, TITLES[n], None) for n in STAGES])
        try:
            for result in report.stages:
                if result.name in MOVES and not self.confirm(f"Stage '{result.title}' may move the piston. Go on?"):
                    result.passed, result.reason = False, "the operator declined a stage that moves the piston"
                    break
                self.log(f"stage {result.name}: {result.title}")
                try:
                    getattr(self, f"_stage_{result.name}")(result)
                except StageFailed as err:
                    result.passed, result.reason = False, str(err)
                except PlcError as err:
                    result.passed, result.reason = False, f"{type(err).__name__}: {err}"
                else:
                    result.passed = True
                if not result.passed:
                    break
        finally:
            self._finish(report)
        return report

    def _finish(self, report: CommissionReport) -> None:
        cli, self.client = self.client, None
        if cli is None:
            return
        try:
            if report.passed:
                st = cli.status()
                if st.state in (State.HOMING, State.RUNNING):
                    cli.stop()
            else:
                cli.outputs_zero(f"commissioning stopped: {report.failure.reason if report.failure else 'failure'}")
        except PlcError:
            cli.outputs_zero("commissioning ended with an error")
        finally:
            cli.close()

    def _connected_client(self) -> PlcClient:
        if self.client is None:
            self.client = PlcClient(estop_budget=self.limits.estop_budget_s).connect(self.host, self.port, self.rack, self.slot)
            deadline = time.monotonic() + 2.0
            while not self.client.heartbeat_running and time.monotonic() < deadline:
                time.sleep(0.01)
        return self.client

    # ------------------------------------------------------------------ 1. connection (reads only)
    def _stage_connection(self, r: StageResult) -> None:
        raw = snap7.Client()
        try:
            try:
                raw.connect(self.host, self.rack, self.slot, self.port)
            except Exception as err:  # noqa: BLE001 - every connect failure is this stage's answer
                raise StageFailed(f"no S7 connection to {self.host}:{self.port} at rack {self.rack}, slot {self.slot}: {err}") from err
            pdu = int(raw.get_pdu_length())
            r.figures["rack"], r.figures["slot"], r.figures["pdu_bytes"] = self.rack, self.slot, pdu
            try:
                info = raw.get_cpu_info()
                r.figures["cpu_module"] = info.ModuleName.decode(errors="replace").strip("\x00 ")
                r.figures["cpu_type"] = info.ModuleTypeName.decode(errors="replace").strip("\x00 ")
            except Exception as err:  # noqa: BLE001 - identity is a figure, not a gate
                r.notes.append(f"CPU identity (SZL 0x001C) not readable: {err}")
            mode = identify.read_mode_byte(raw)
            r.figures["cpu_mode"] = "RUN" if mode == CpuMode.RUN else f"STOP ({mode})"
        finally:
            try:
                raw.disconnect()
            except Exception:  # noqa: BLE001
                pass
        if pdu != I.CPU_PDU_BYTES:
            raise StageFailed(f"the CPU negotiated a PDU of {pdu} bytes; a CPU 314 negotiates {I.CPU_PDU_BYTES}: "
                              "is this the rig's CPU?")
        if mode != CpuMode.RUN:
            raise StageFailed("the CPU is in STOP: put it in RUN (mode switch) and start again")

    # ------------------------------------------------------------------ 2. program (reads only)
    def _stage_program(self, r: StageResult) -> None:
        raw = snap7.Client()
        try:
            raw.connect(self.host, self.rack, self.slot, self.port)
            problem = identify.program_problem(raw)
            sig = identify.read_signature(raw) if problem is None else None
            if problem is None:  # stage 1 proved RUN: OB35 must be counting its cycles
                problem = identify.liveness_problem(raw)
        except identify.LINK_ERRORS as err:
            raise StageFailed(f"the link broke while reading the program's DBs: {err}") from err
        finally:
            try:
                raw.disconnect()
            except Exception:  # noqa: BLE001
                pass
        r.figures["db_sizes_expected"] = {f"DB{k}": v for k, v in I.DB_SIZES.items()}
        if problem is not None:
            raise StageFailed(f"{problem}. A CPU with an empty or a foreign program is never driven")
        assert sig is not None  # read when there was no problem
        version = int.from_bytes(sig[:2], "big", signed=True)
        r.figures["program_version"], r.figures["magic"] = version, f"{int.from_bytes(sig[2:6], 'big'):#010x}"

    # ------------------------------------------------------------------ 3. watchdog
    def _stage_watchdog(self, r: StageResult) -> None:
        cli = self._connected_client()
        cli.upload_tables(np.zeros(10, np.int16))
        cli.start_run(I.ValveMask.VALVE1, 60000)  # zero table: only homing moves the piston (to the centre)
        self._wait(cli, lambda s: s.state != State.HOMING, 15.0, "homing to end")
        st = cli.status()
        if st.state != State.RUNNING:
            raise StageFailed(f"the zero-table run did not start: state {st.state.name}, fault {_fault(st)}")
        cli.stop_heartbeat()
        t0 = time.monotonic()
        lim = self.limits
        st = self._wait(cli, lambda s: s.state != State.RUNNING, lim.watchdog_wait_s, "the watchdog to trip", soft=True)
        trip = time.monotonic() - t0
        cli.resume_heartbeat()
        r.figures["trip_after_heartbeat_stop_s"] = round(trip, 3)
        r.figures["window_s"] = [round(w, 3) for w in lim.watchdog_window_s]
        if st is None or st.state != State.FAULT or st.fault != Fault.WATCHDOG:
            raise StageFailed(f"the PLC did not trip its watchdog within {lim.watchdog_wait_s:g} s of the heartbeat stopping")
        r.figures["outputs_after"] = [st.out1, st.out2]
        if not st.outputs_zero:
            raise StageFailed(f"outputs {st.out1}, {st.out2} counts after the watchdog trip; they must be 0")
        if not lim.watchdog_window_s[0] <= trip <= lim.watchdog_window_s[1]:
            raise StageFailed(f"the watchdog tripped {trip:.3f} s after the heartbeat stopped, outside "
                              f"{lim.watchdog_window_s[0]:.2f}..{lim.watchdog_window_s[1]:.2f} s")
        cli.reset()

    # ------------------------------------------------------------------ 4. e-stop
    def _stage_estop(self, r: StageResult) -> None:
        cli = self._connected_client()
        lim = self.limits
        writes, seen = [], []
        for _ in range(ESTOP_PRESSES):
            t0 = time.perf_counter()
            cli.estop()
            t1 = time.perf_counter()
            st = self._wait(cli, lambda s: s.estop_active and s.state == State.FAULT and s.outputs_zero, lim.estop_wait_s,
                            "the e-stop to be seen", poll=0.0005)
            seen.append(time.perf_counter() - t0)
            writes.append(t1 - t0)
            if st.fault != Fault.ESTOP:
                raise StageFailed(f"e-stop gave fault {_fault(st)}, not an e-stop")
            cli.reset()
        r.figures.update({
            "presses": len(writes),
            "write_ms": _stats(writes), "outputs_zero_seen_ms": _stats(seen),
            "limits_ms": {"write": lim.estop_write_s * 1e3, "seen": lim.estop_seen_s * 1e3},
        })
        if max(writes) > lim.estop_write_s:
            raise StageFailed(f"an e-stop write took {max(writes) * 1e3:.1f} ms (limit {lim.estop_write_s * 1e3:g} ms)")
        if max(seen) > lim.estop_seen_s:
            raise StageFailed(f"an e-stop took {max(seen) * 1e3:.1f} ms to show in the status (limit "
                              f"{lim.estop_seen_s * 1e3:g} ms)")

    # ------------------------------------------------------------------ 4b. the hardwired e-stop chain
    def _stage_chain(self, r: StageResult) -> None:
        cli = self._connected_client()
        cli.upload_tables(np.zeros(10, np.int16))
        self._heartbeat_ready(cli)
        cli.start_run(I.ValveMask.VALVE1, 600000)  # zero table: homing centres the piston, then 0 V for 10 min
        st = self._wait(cli, lambda s: s.state != State.HOMING, 15.0, "homing to end")
        if st.state != State.RUNNING:
            raise StageFailed(f"the zero-table run did not start: state {st.state.name}, fault {_fault(st)}")
        r.figures["enable_while_running"] = st.enable
        if not st.enable:
            raise StageFailed("the valve enable (Q4.2) is off while running: check the program version and its wiring")
        self.confirm("OPEN the e-stop chain now (press an e-stop button), then answer yes")
        self.log(f"waiting up to {CHAIN_WAIT_S:g} s for the PLC to see the e-stop chain open")
        t0 = time.monotonic()
        st = self._wait(cli, lambda s: s.chain_open or s.state != State.RUNNING, CHAIN_WAIT_S, "the chain to open",
                        soft=True)
        if st is None or not st.chain_open:
            cli.stop()
            raise StageFailed(f"the PLC did not see the e-stop chain open within {CHAIN_WAIT_S:g} s (I0.2 stayed "
                              "closed): is the chain wired to I0.2, or is the input bridged?")
        st = self._wait(cli, lambda s: s.state == State.FAULT, 1.0, "the chain fault", soft=True) or st
        r.figures["seen_after_s"] = round(time.monotonic() - t0, 3)
        r.figures["fault"], r.figures["enable_after"] = _fault(st), st.enable
        if st.state != State.FAULT or st.fault != Fault.ESTOP_CHAIN:
            raise StageFailed(f"with the chain open the PLC shows state {st.state.name}, fault {_fault(st)}; "
                              "it must fault 'e-stop chain'")
        if st.enable or not st.outputs_zero:
            raise StageFailed(f"with the chain open the valve enable is {'on' if st.enable else 'off'} and the "
                              f"outputs are {st.out1}, {st.out2}: the enable must drop and the outputs be 0")
        try:
            cli.reset()
            refused = False
        except PlcError:
            refused = True
        r.figures["reset_refused_while_open"] = refused
        if not refused or cli.status().state != State.FAULT:
            raise StageFailed("RESET cleared the fault while the e-stop chain was open: no command may do that")
        self.confirm("CLOSE the e-stop chain again (release the button), then answer yes")
        self.log(f"waiting up to {CHAIN_WAIT_S:g} s for the e-stop chain to close")
        if self._wait(cli, lambda s: not s.chain_open, CHAIN_WAIT_S, "the chain to close", soft=True) is None:
            raise StageFailed(f"the e-stop chain was not closed again within {CHAIN_WAIT_S:g} s")
        cli.reset()

    # ------------------------------------------------------------------ 5. each valve alone
    def _stage_valves(self, r: StageResult) -> None:
        if self.export_dir is None:
            raise StageFailed("this stage measures through the VIBXPERT export: give --export-dir")
        from rig.vibxpert.parser import parse_export

        cli = self._connected_client()
        tab = command_table(VALVE_TEST_HZ, VALVE_TEST_PCT)
        n = tab.run_samples(VALVE_TEST_PERIODS)
        cli.upload_tables(tab.counts)
        played = expand_table(tab.counts, n)
        zero = np.zeros_like(played)
        model = {}
        for valve, (u1, u2) in {1: (played, zero), 2: (zero, played)}.items():
            traj = simulate_counts(self.params, u1, u2)
            model[valve] = trajectory_harmonics(traj, VALVE_TEST_HZ, VALVE_TEST_PERIODS).coeffs[0]
        ideal = self.params.with_updates(output_conversion_time=0.0)  # the model with the ideal 1 ms hold
        model_ideal = trajectory_harmonics(simulate_counts(ideal, played, zero), VALVE_TEST_HZ,
                                           VALVE_TEST_PERIODS).coeffs[0]
        measured = {}
        for channel, mask in ((0, I.ValveMask.VALVE1), (1, I.ValveMask.VALVE2)):
            self._heartbeat_ready(cli)
            rid = cli.start_run(mask, n)
            cli.wait_done(n * I.CYCLE_S + 20.0, rid)
            path = self._wait_export(rid)
            rec = parse_export(path)
            measured[channel] = rec.harmonics(VALVE_TEST_HZ, n * I.CYCLE_S, VALVE_TEST_PERIODS).coeffs[0]
        ratio = {c: measured[c] / model[c + 1] for c in (0, 1)}
        delay_problem = self._chain_delay(r, measured[0] / model_ideal, model[1] / model_ideal)
        gain = {c: float(abs(ratio[c])) for c in ratio}
        phase = {c: _wrap_deg(float(np.degrees(np.angle(ratio[c])))) for c in ratio}
        r.figures.update({"command_pct": VALVE_TEST_PCT, "frequency_hz": VALVE_TEST_HZ,
                          "gain_vs_model": {"valve 1 (channel 0)": gain[0], "valve 2 (channel 1)": gain[1]},
                          "phase_vs_model_deg": {"valve 1 (channel 0)": phase[0], "valve 2 (channel 1)": phase[1]},
                          "tolerance": GAIN_TOLERANCE})
        inverted = {c: abs(phase[c]) > PHASE_LIMIT_DEG for c in (0, 1)}
        if inverted[0] and inverted[1]:
            raise StageFailed("the accelerometer is inverted: both valves respond 180 degrees against the model, "
                              "while homing on the position transducer ran the right way (check the sensor's "
                              "mounting direction and sign)")
        if inverted[1]:
            raise StageFailed("valve 2 is inverted: a positive command on channel 1 moves the rod the wrong way "
                              f"({phase[1]:.0f} degrees against the model); check its wiring")
        if inverted[0]:
            raise StageFailed(f"valve 1 is inverted ({phase[0]:.0f} degrees against the model); check its wiring")
        # channel mapping: can the two valves be told apart by their response at all?
        valves_differ = abs(abs(model[2]) / abs(model[1]) - 1.0) > GAIN_TOLERANCE / 2
        if valves_differ:
            straight = abs(np.log(gain[0])) + abs(np.log(gain[1]))
            crossed = abs(np.log(abs(measured[0] / model[2]))) + abs(np.log(abs(measured[1] / model[1])))
            r.figures["mapping_misfit"] = {"as wired": float(straight), "swapped": float(crossed)}
            if crossed < straight:
                raise StageFailed("the output channels are swapped: channel 0 drives the valve the model calls "
                                  "valve 2 (its response fits valve 2); swap the SM332 wiring")
            r.figures["channel_mapping"] = "as wired: channel 0 drives valve 1"
        else:
            # Every response of this rig to (u1, u2) is symmetric under exchanging two identical
            # valves: no run, single, dual or differential, can tell which one a channel drives.
            r.figures["channel_mapping"] = "not determined (identical valves in the model)"
            r.notes.append("channel mapping cannot be told from the response: the model's valves are identical. "
                           "Confirm by hand that channel 0 (PQW256) drives valve 1.")
        off = {c: abs(gain[c] - 1.0) > GAIN_TOLERANCE for c in (0, 1)}
        if off[0] and off[1] and abs(gain[0] / gain[1] - 1.0) < GAIN_TOLERANCE / 2:
            k = (gain[0] + gain[1]) / 2
            raise StageFailed(f"the sensor's sensitivity is {k:.3g} times what the model expects on both valves "
                              "(or both flow gains are): check the sensor sensitivity setting and its calibration sheet")
        for c in (0, 1):
            if off[c]:
                raise StageFailed(f"valve {c + 1}'s flow gain is {gain[c]:.3g} times the model's "
                                  f"(tolerance +-{GAIN_TOLERANCE:.0%})")
        if delay_problem:  # last: an inverted valve or sensor is named as such, not as a delay
            raise StageFailed(delay_problem)

    def _chain_delay(self, r: StageResult, measured_vs_ideal: complex, stage_vs_ideal: complex) -> str | None:
        """Valve 1's chain delay beyond the ideal 1 ms hold, measured and as the configured SM332 stage
        has it, as figures; the reason to fail when they differ by more than DELAY_TOLERANCE_S (every
        sweep would show it), else None."""
        w = 2 * np.pi * VALVE_TEST_HZ
        measured = -float(np.angle(measured_vs_ideal)) / w
        expected = -float(np.angle(stage_vs_ideal)) / w
        r.figures["chain_delay_vs_ideal_hold_ms"] = {"measured (valve 1)": round(measured * 1e3, 3),
                                                     "configured output stage": round(expected * 1e3, 3)}
        r.figures["output_stage"] = {"output_conversion_time_s": self.params.output_conversion_time,
                                     "output_channels": self.params.output_channels}
        if abs(measured - expected) <= DELAY_TOLERANCE_S:
            return None
        return (f"valve 1's chain is {measured * 1e3:.2f} ms slower than the ideal 1 ms hold; the configured output "
                f"stage ({self.params.output_channels} channels x {self.params.output_conversion_time * 1e3:g} ms) "
                f"gives {expected * 1e3:.2f} ms: set [extensions] output_conversion_time / output_channels for the "
                "fitted SM332 (docs/plc-interface.md), or look for an unmodelled delay (valve dynamics)")

    def _wait_export(self, run_id: int) -> Path:
        if self.export_dir is None:
            raise StageFailed("this stage measures through the VIBXPERT export: give --export-dir")
        path = self.export_dir / I.export_name(run_id)
        deadline = time.monotonic() + self.export_timeout_s
        while not path.exists():
            if time.monotonic() > deadline:
                raise StageFailed(f"no VIBXPERT export {path.name} in {self.export_dir} within "
                                  f"{self.export_timeout_s:g} s of run {run_id}")
            time.sleep(0.05)
        time.sleep(0.1)  # let the writer finish the file
        return path

    # ------------------------------------------------------------------ 6. end stops and homing
    def _stage_homing(self, r: StageResult) -> None:
        """Drive valve 1 at 1 V into each end stop, then home from there: the limit switches must
        open (the PLC faults 'end stop', outputs 0) and homing must leave the switch and centre."""
        cli = self._connected_client()
        pct = 100.0 * ENDSTOP_DRIVE_COUNTS / I.FULL_SCALE_COUNTS
        r.figures["drive_pct"] = round(pct, 2)
        escape_mm = I.HOMING_ESCAPE_COUNTS / I.POSITION_FULL_SCALE_COUNTS * self.params.stroke / 2 * 1e3
        r.figures["escape_beyond_mm"] = round(escape_mm, 1)
        for sign, end in ((1, "+"), (-1, "-")):
            drive = np.full(10, sign * ENDSTOP_DRIVE_COUNTS, np.int16)
            to_end_s = self._model_time_to_stroke_end(drive)
            if to_end_s is None:
                raise StageFailed(f"the model predicts no motion at {pct:.0f} % command on valve 1 (its spool "
                                  "overlap takes it all): the end stops cannot be driven; check them by hand")
            n = int(min(ENDSTOP_TIME_FACTOR * to_end_s + ENDSTOP_MARGIN_S, 2**31 / 1e3 - 1) / I.CYCLE_S)
            cli.upload_tables(drive)
            self._heartbeat_ready(cli)
            rid = cli.start_run(I.ValveMask.VALVE1, n)
            try:
                st = cli.wait_done(n * I.CYCLE_S + I.HOMING_MAX_CYCLES * I.CYCLE_S + 20.0, rid)
            except PlcFault as err:
                st = err.status
            if st.state != State.FAULT or st.fault != Fault.END_STOP:
                raise StageFailed(f"driving valve 1 at {sign * pct:+.0f} % for {n * I.CYCLE_S:.1f} s did not open the "
                                  f"{end} limit switch (state {st.state.name}, fault {_fault(st)}; the model reaches "
                                  f"its end of stroke after {to_end_s:.1f} s): check the switch and its wiring to PIB0")
            if not st.outputs_zero:
                raise StageFailed(f"outputs {st.out1}, {st.out2} counts after the {end} end stop; they must be 0")
            at_s = st.sample_index * I.CYCLE_S
            at_mm = self._model_travel_mm(drive, st.sample_index)
            r.figures[f"{end} end stop after s"] = round(at_s, 3)
            r.figures[f"{end} end stop at mm (model travel)"] = None if at_mm is None else round(at_mm, 1)
            if at_mm is not None and abs(at_mm) < escape_mm:
                raise StageFailed(f"the {end} limit switch opened after {at_s:.2f} s, about {abs(at_mm):.1f} mm from the "
                                  f"centre by the model's travel: homing can leave an open end stop only beyond "
                                  f"{escape_mm:.1f} mm, so this one would trap the piston; move the switch outward")
            cli.reset()
            cli.upload_tables(np.zeros(10, np.int16))
            c0 = cli.status().cycle_count
            self._heartbeat_ready(cli)
            rid = cli.start_run(I.ValveMask.VALVE1, 1)
            try:
                st = cli.wait_done(I.HOMING_MAX_CYCLES * I.CYCLE_S + 20.0, rid)
            except PlcFault as err:
                raise StageFailed(f"homing from the {end} end stop failed: {_fault(err.status)}") from None
            r.figures[f"homing from {end} end s"] = round(I.wrap_dint(st.cycle_count - c0) * I.CYCLE_S, 3)
        r.figures["tolerance_counts"] = I.HOMING_TOL_COUNTS

    @staticmethod
    def _heartbeat_ready(cli: PlcClient, bound_s: float = 2.0) -> None:
        """Wait (bounded) for the client's own heartbeat check: on a busy host a beat can be late,
        and start_run refuses while the last one is older than three periods."""
        deadline = time.monotonic() + bound_s
        while not cli.heartbeat_running and time.monotonic() < deadline:
            time.sleep(0.01)

    def _model_time_to_stroke_end(self, drive: np.ndarray) -> float | None:
        """When the model's piston, driven by ``drive`` on valve 1 from the centre, reaches the end of
        its stroke (None: it does not move)."""
        n = int(ENDSTOP_PROBE_S / I.CYCLE_S)
        u = expand_table(drive, n)
        try:
            x = np.asarray(simulate_counts(self.params, u, np.zeros_like(u)).x)
        except SimulationError:
            return ENDSTOP_PROBE_S
        half = len(x) // 2
        v = (x[-1] - x[half]) / (ENDSTOP_PROBE_S / 2)
        if abs(v) * ENDSTOP_PROBE_S < 1e-4:  # under 0.1 mm in the probe
            return None
        return ENDSTOP_PROBE_S + max(self.params.stroke / 2 - abs(x[-1]), 0.0) / abs(v)

    def _model_travel_mm(self, drive: np.ndarray, samples: int) -> float | None:
        """Where the model's piston is after ``samples`` of ``drive`` from the centre (None: beyond its stroke)."""
        u = expand_table(drive, max(int(samples), 1))
        try:
            return float(np.asarray(simulate_counts(self.params, u, np.zeros_like(u)).x)[-1]) * 1e3
        except SimulationError:
            return None

    # ------------------------------------------------------------------ helpers
    def _wait(self, cli: PlcClient, pred, timeout: float, what: str, soft: bool = False, poll: float = 0.005):
        deadline = time.monotonic() + timeout
        while True:
            st = cli.status()
            if pred(st):
                return st
            if time.monotonic() > deadline:
                if soft:
                    return st
                raise StageFailed(f"timed out after {timeout:g} s waiting for {what}: state {st.state.name}, "
                                  f"fault {_fault(st)}")
            time.sleep(poll)


def _fault(st) -> str:
    return I.FAULT_TEXT.get(st.fault, str(st.fault))


def _stats(xs: list[float]) -> dict:
    ms = [x * 1e3 for x in xs]
    return {"min": round(min(ms), 3), "median": round(statistics.median(ms), 3), "max": round(max(ms), 3)}
