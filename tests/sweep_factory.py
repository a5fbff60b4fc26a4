"""Synthetic measured sweeps with a hidden model extension (test support).

Two ways to make one, both ending in a sweep folder in the spec layout
(export files + sweep.csv, written with rig.vibxpert.sweep_folder.write_sweep):

* ``backend="emulator"``: drive the emulated CPU 314 (rig/sim) over
  S7 TCP with the project's PlcClient — upload the table, start the run, wait
  for it, collect the emulated VIBXPERT's export. The hidden extension is the
  emulator's ``effects``.
* ``backend="stepper"``: the same physics without the PLC: the model as an
  emulated rig (RigStepper, 32 substeps), the accelerometer resampled at
  25.6 kHz, sensor noise 0.5 % of the signal's std + 0.003 m/s² (seeded).

The magnitude of each hidden cause is drawn from ``MAGNITUDES`` with a seeded
generator; the diagnosis is never told it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from rig.model import RigStepper, command_table, expand_table, load_params
from rig.model.params import RigParams
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import SweepRun, write_sweep

FREQUENCIES = (5, 10, 20, 30, 40, 50)
COMMANDS = (20, 60, 100)
MODES = ("single", "dual")
SAMPLE_RATE_HZ = 25600.0
NOISE_RELATIVE = 0.005
NOISE_FLOOR = 0.003  # m/s²

# cause -> (RigParams field, sampler(rng) -> value). Ranges chosen so the effect is
# clearly above the 0.5 % / 0.5° threshold on this grid (checked in docs/diagnosis.md).
MAGNITUDES = {
    "valve_dynamics": ("valve_time_constant", lambda r: r.uniform(1e-3, 4e-3)),
    "valve_mismatch": ("valve2_gain_ratio", lambda r: r.uniform(0.70, 0.90)),
    "overlap": ("spool_overlap", lambda r: r.uniform(0.03, 0.10) * 1e-3),
    "leakage": ("leakage_coefficient", lambda r: 10 ** r.uniform(math.log10(2e-12), math.log10(6e-12))),
    "friction": ("coulomb_friction", lambda r: r.uniform(100.0, 300.0)),
    "supply_droop": ("pump_flow", lambda r: r.uniform(2.0e-4, 3.5e-4)),
    "junction_loss": ("junction_loss", lambda r: r.uniform(0.2, 1.0)),
    "bulk_modulus": ("bulk_modulus", lambda r: r.uniform(2.5e8, 5e8)),
    "sensor_gain": ("sensor_gain", lambda r: r.uniform(0.90, 0.96) if r.random() < 0.5 else r.uniform(1.04, 1.10)),
}
# The wider catalogue (rig/model, docs/model.md): (fields, sampler(rng) -> values).
MAGNITUDES_V2 = {
    "valve2_lag": (("valve2_lag",), lambda r: (r.uniform(1e-3, 4e-3),)),
    "measurement_delay": (("measurement_delay",), lambda r: (r.uniform(0.3e-3, 1.5e-3),)),
    "external_load": (("load_stiffness", "load_mass"), lambda r: (r.uniform(1e6, 4e6), r.uniform(5.0, 20.0))),
    "tank_pressure": (("tank_pressure",), lambda r: (r.uniform(3e5, 1e6),)),
    "supply_pressure": (("supply_pressure",), lambda r: (6.0e6 * (r.uniform(0.92, 0.96) if r.random() < 0.5 else r.uniform(1.04, 1.08)),)),
}


def all_causes() -> list[str]:
    return [*MAGNITUDES, *MAGNITUDES_V2]


def draw_effects(causes, seed: int) -> dict[str, float]:
    """{RigParams field: value} for a truth made of ``causes``, each at a seeded random magnitude."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for name in causes:
        if name in MAGNITUDES:
            field, sampler = MAGNITUDES[name]
            out[field] = float(sampler(rng))
        else:
            fields, sampler = MAGNITUDES_V2[name]
            out.update({f: float(v) for f, v in zip(fields, sampler(rng))})
    return out


def sensor_resonance(f_n: float = 150.0, zeta: float = 0.05):
    """A record hook: a second-order resonance of the accelerometer's mount (outside every catalogue).

    The measured acceleration passes through H(s) = w_n^2 / (s^2 + 2 zeta w_n s + w_n^2),
    discretised by the bilinear transform at the record's sample rate."""
    from scipy.signal import bilinear, lfilter

    w = 2 * math.pi * f_n

    def hook(i, point, rec: ExportRecord) -> ExportRecord:
        b, a = bilinear([w * w], [1.0, 2 * zeta * w, w * w], fs=rec.sample_rate_hz)
        return _with_values(rec, lfilter(b, a, rec.values))

    return hook


def bad_run(index: int, factor: float = 0.94):
    """A record hook: run ``index`` reads ``factor`` times the truth (a sensor that slipped on its base)."""

    def hook(i, point, rec: ExportRecord) -> ExportRecord:
        return _with_values(rec, rec.values * factor) if i == index else rec

    return hook


def extra_noise(relative: float, seed: int):
    """A record hook: white sensor noise of ``relative`` times the signal's standard deviation."""

    def hook(i, point, rec: ExportRecord) -> ExportRecord:
        rng = np.random.default_rng([seed, i])
        return _with_values(rec, rec.values + rng.normal(0.0, relative * float(np.std(rec.values)), rec.values.size))

    return hook


def chain_bias(gain: float, delay_s: float, then=None):
    """A record hook: a systematic error of the measurement chain the diagnosis is not told: every
    record reads ``gain`` times the truth and its time stamps are ``delay_s`` late (a trigger
    latency). ``then``: another record hook applied first."""
    import dataclasses

    def hook(i, point, rec: ExportRecord) -> ExportRecord:
        if then is not None:
            rec = then(i, point, rec)
        return dataclasses.replace(rec, values=np.asarray(rec.values, dtype=float) * gain,
                                   trigger_delay_s=rec.trigger_delay_s + delay_s)

    return hook


def _with_values(rec: ExportRecord, values) -> ExportRecord:
    import dataclasses

    return dataclasses.replace(rec, values=np.asarray(values, dtype=float))


@dataclass(frozen=True)
class HiddenCause:
    cause: str  # a §6 name or "none"
    field: str | None
    value: float | None

    @property
    def effects(self) -> dict[str, float]:
        return {self.field: self.value} if self.field else {}


def draw_cause(cause: str, seed: int) -> HiddenCause:
    """The hidden truth for ``cause``: a seeded random magnitude from MAGNITUDES."""
    if cause == "none":
        return HiddenCause("none", None, None)
    field, sampler = MAGNITUDES[cause]
    return HiddenCause(cause, field, float(sampler(np.random.default_rng(seed))))


def grid(frequencies=FREQUENCIES, commands=COMMANDS, modes=MODES) -> list[tuple[float, float, str]]:
    return [(f, c, m) for f in frequencies for c in commands for m in modes]


def _file_name(i: int, f: float, c: float, m: str) -> str:
    return f"{i + 1:04d}_f{f:g}_c{c:g}_{m}.txt"


def stepper_sweep(folder: Path, params: RigParams, seed: int, points=None, periods: int = 8) -> Path:
    """Write a sweep made with RigStepper; returns the folder."""
    rng = np.random.default_rng(seed)
    stepper = RigStepper(params)
    runs = []
    for i, (f, c, m) in enumerate(points or grid()):
        table = command_table(f, c, params.plc_period)
        n = table.run_samples(periods)
        u1 = expand_table(table.counts, n)
        u2 = u1 if m == "dual" else np.zeros_like(u1)
        stepper.reset()
        stepper.advance(u1, u2)
        _, a = stepper.acceleration_record(SAMPLE_RATE_HZ, n * params.plc_period)
        a = a + rng.normal(0.0, NOISE_RELATIVE * float(np.std(a)) + NOISE_FLOOR, a.size)
        rec = ExportRecord("acceleration", "m/s²", SAMPLE_RATE_HZ, a, 0.0,
                           {"Device": "VIB 5.325;SN 00-0000", "Comment": f"f={f:g} Hz c={c:g} % valves={m}"})
        runs.append(SweepRun(_file_name(i, f, c, m), float(f), float(c), m, periods, rec))
    write_sweep(folder, runs, digits=9)
    return folder


def emulator_sweep(folder: Path, effects: Mapping[str, float], seed: int, points=None, periods: int = 8,
                   timeout_s: float = 60.0, record_hook=None) -> Path:
    """Write a sweep measured on the emulated PLC + rig + VIBXPERT over S7 TCP; returns the folder.

    ``record_hook(i, (f, c, valves), record) -> record`` (test-only) changes what the
    emulated sensor path delivers: an effect outside the model, a bad run, more noise."""
    from rig.plc.client import PlcClient
    from rig.vibxpert.parser import parse_export
    from rig.sim.emulator import EmulatedPlc

    folder = Path(folder)
    export_dir = folder.parent / f".{folder.name}_exports"
    plc = EmulatedPlc(port=0, export_dir=export_dir, effects=dict(effects), seed=seed, time_scale=0.0).start()
    client = PlcClient()
    try:
        client.connect("127.0.0.1", plc.port)
        runs = []
        ts = plc.params.plc_period
        for i, (f, c, m) in enumerate(points or grid()):
            table = command_table(f, c, ts)
            run_id = _measure(client, table.counts, m, table.run_samples(periods), timeout_s)
            rec = parse_export(plc.wait_for_export(run_id, timeout_s))
            if record_hook is not None:
                rec = record_hook(i, (f, c, m), rec)
            runs.append(SweepRun(_file_name(i, f, c, m), float(f), float(c), m, periods, rec))
    finally:
        try:
            client.close()
        finally:
            plc.stop()
    write_sweep(folder, runs, digits=9)
    return folder


def _measure(client, counts, valves: str, n_samples: int, timeout_s: float, attempts: int = 5) -> int:
    """One run on the emulated rig; returns its run id.

    On a loaded test machine the client's heartbeat thread can be starved and the
    PLC then refuses a start or trips its watchdog; like an operator, wait for the
    heartbeat, reset and measure the run again (a failed run writes no export).
    """
    import time

    from rig.plc.errors import PlcError

    last: Exception | None = None
    for _ in range(attempts):
        deadline = time.monotonic() + 5.0
        while not client.heartbeat_running and time.monotonic() < deadline:
            time.sleep(0.01)
        try:
            client.upload_tables(counts)
            run_id = client.start_run(valves, n_samples)
            client.wait_done(timeout_s, run_id)
            return run_id
        except PlcError as err:
            last = err
            try:
                client.reset()
            except PlcError:
                pass
    raise RuntimeError(f"the emulated rig did not complete a run in {attempts} attempts: {last}")


def make_sweep(folder: str | Path, hidden: HiddenCause, seed: int, backend: str = "emulator", points=None) -> Path:
    folder = Path(folder)
    if backend == "emulator":
        return emulator_sweep(folder, hidden.effects, seed, points)
    if backend == "stepper":
        return stepper_sweep(folder, load_params(overrides=hidden.effects), seed, points)
    raise ValueError(f"backend {backend!r} is not 'emulator' or 'stepper'")
