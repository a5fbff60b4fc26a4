"""The PLC path: e-stop latency and the emulated measurement chain's accuracy.

- e-stop: the client call's wall time (median, max over 20 trials) during a
  run at real time, and how many emulated PLC cycles passed after the call
  returned before both outputs were 0 (the requirement: within 2 cycles, and
  the call < 50 ms);
- the chain (emulated PLC -> rig model -> VIBXPERT export file -> parser ->
  harmonic fit) against the model run directly, without sensor noise.
"""

from __future__ import annotations

import statistics
import tempfile
import time

from rig.model import command_table, load_params, simulate_table, trajectory_harmonics
from rig.plc.client import PlcClient
from rig.vibxpert.parser import parse_export
from rig.sim.emulator import EmulatedPlc


def _estop_trials(n: int = 20) -> None:
    with tempfile.TemporaryDirectory() as tmp, EmulatedPlc(export_dir=tmp, time_scale=1.0) as emu:
        client = PlcClient().connect("127.0.0.1", emu.port)
        try:
            client.upload_tables(command_table(5, 100).counts)
            times, cycles = [], []
            for _ in range(n):
                client.start_run("single", 1600)
                deadline = time.monotonic() + 5
                while emu.outputs == (0, 0) and time.monotonic() < deadline:
                    time.sleep(0.002)
                t0 = time.perf_counter()
                client.estop()
                times.append(time.perf_counter() - t0)
                c_acked = emu.cycle_count  # the PLC has acknowledged the write
                while emu.outputs != (0, 0):
                    time.sleep(0.0005)
                cycles.append(max(emu.cycle_count - c_acked, 0))
                client.reset()
            print(f"e-stop client call over {n} runs at real time: median {statistics.median(times) * 1e3:.2f} ms, "
                  f"max {max(times) * 1e3:.2f} ms (requirement < 50 ms)")
            print(f"PLC cycles after the acknowledged write until both outputs were 0: median {statistics.median(cycles):g}, "
                  f"max {max(cycles)} (requirement <= 2; tests/integration/test_emulator.py checks the stamped cycle itself)")
        finally:
            client.close()


def _chain() -> None:
    p = load_params()
    with tempfile.TemporaryDirectory() as tmp, EmulatedPlc(export_dir=tmp, noise=False) as emu:
        client = PlcClient().connect("127.0.0.1", emu.port)
        try:
            worst_a = worst_p = 0.0
            for f, c in ((5, 100), (20, 40), (50, 100)):
                tab = command_table(f, c)
                n = tab.run_samples(8)
                client.upload_tables(tab.counts)
                rid = client.start_run("single", n)
                client.wait_done(30, rid)
                rec = parse_export(emu.wait_for_export(rid, 10))
                hm = rec.harmonics(f, n * 1e-3, 8)
                hs = trajectory_harmonics(simulate_table(p, tab, "single"), f)
                worst_a = max(worst_a, abs(hm.amplitude() / hs.amplitude() - 1))
                worst_p = max(worst_p, abs(hm.phase_deg() - hs.phase_deg()))
            print(f"emulated chain vs model, no sensor noise, 5/20/50 Hz: amplitude within {worst_a * 100:.4f} %, "
                  f"phase within {worst_p:.4f}°")
        finally:
            client.close()


def run() -> None:
    _estop_trials()
    _chain()
