"""make_sweep: a measured sweep folder with hidden causes and a real measurement chain.

    truth = make_sweep(folder, causes={"junction_loss": None, "friction": 150.0},
                       chain={"dac": {"conversion_time": 8e-4, "channels": 2}, "hum": {"relative": 0.01}},
                       quantity="acceleration", seed=3)

writes export files and ``sweep.csv`` that ``rig.diagnose.load.load_sweep`` reads, and returns
the truth (JSON-able): the causes, {RigParams field: value} under ``effects``, the chain as used
(with each run's D/A phase, hum phase and noise sigma), the quantity and the files.

``chain`` keys (all optional): ``dac`` {conversion_time [s], channels, phase [s] | None = drawn per
run}; ``hum`` {amplitude [SI] | relative (to the run's std), frequency [Hz] = 50, harmonics = (1,)};
``creep`` {rate [m/s], settle [m], tau [s]}; ``clock_ppm``; ``resonance`` {frequency [Hz], damping};
``trigger_delay_ms``; and the file layout: ``sample_rate`` [Hz] = 12800, ``unit``, ``decimal`` "," | ".",
``newline``, ``encoding``, ``time_column``. ``noise`` = (relative to the run's std, absolute [SI]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tests.independent import chain as ch
from tests.independent import export
from tests.independent.causes import MEASUREMENT_SIDE, own_parameters, resolve
from tests.independent.physics import Batch, Physics, Trajectory, integrate, run_samples, substeps_for, table_counts

FREQUENCIES = (5, 10, 20, 30, 40, 50)
COMMANDS = (20, 60, 100)
MODES = ("single", "dual")
SAMPLE_RATE = 12800.0  # 2.56 x 5 kHz: whole samples per period at 5, 8, 10, 20, 40, 50 Hz
DEFAULT_NOISE = (0.005, 0.0)
DEFAULT_PERIODS = 8


def grid(frequencies=FREQUENCIES, commands=COMMANDS, modes=MODES) -> list[tuple[float, float, str]]:
    return [(float(f), float(c), m) for f in frequencies for c in commands for m in modes]


@dataclass
class Simulated:
    points: list[tuple[float, float, str]]
    durations: np.ndarray
    traj: Trajectory
    dac_phases: list[float]
    stage_voltages: list[tuple[np.ndarray, np.ndarray]]  # per stage position: (u1, u2) of shape (steps, n)
    h: float


def simulate(points, physics: Physics, *, periods: int = DEFAULT_PERIODS, dac: dict | None = None,
             rng: np.random.Generator | None = None, extra_s: float = 0.0, substeps: int | None = None) -> Simulated:
    """Integrate every run of ``points`` ((f, c, mode), mode single | dual | ideal) in one batch."""
    rng = rng or np.random.default_rng(0)
    b = Batch(physics, np.array([m == "ideal" or physics.ideal_tees for _, _, m in points]))
    Ts = physics.Ts
    h = Ts / (substeps or substeps_for(physics))
    durations = np.array([run_samples(f, periods, Ts) * Ts for f, _, _ in points])
    tc = float((dac or {}).get("conversion_time", 0.0) or 0.0)
    tm = int((dac or {}).get("channels", 2)) * tc
    phases = []
    for _ in points:
        given = (dac or {}).get("phase")
        phases.append(float(given) % tm if given is not None and tm else float(rng.uniform(0.0, tm)) if tm else 0.0)
    if tm:
        # the valve voltages change only at the module's conversions, phi + i t_c: a step that divides
        # t_c and a grid that starts on phi (mod h) put every change on a step boundary
        h = tc / math.ceil(tc / h)
        t0 = np.array([ph % h for ph in phases])
    else:
        t0 = np.zeros(len(points))
    steps = int(math.ceil((durations.max() + extra_s + 2e-3) / h))
    volts = []
    for offs in ch.stage_times(steps, h):
        u1 = np.empty((steps, len(points)))
        u2 = np.empty((steps, len(points)))
        for i, (f, cmd, m) in enumerate(points):
            table = table_counts(f, cmd, Ts)
            a, bb = ch.valve_voltages(t0[i] + offs, table, run_samples(f, periods, Ts), "single" if m == "single" else "dual",
                                      Ts, dac, phases[i])
            u1[:, i], u2[:, i] = a, bb
        volts.append((u1, u2))

    def command(k: int, c: int):
        return volts[c][0][k], volts[c][1][k]

    traj = integrate(b, command, steps, h, durations, t0)
    return Simulated(list(points), durations, traj, phases, volts, h)


def _file_name(i: int, f: float, c: float, m: str) -> str:
    return f"{i + 1:04d}_f{f:g}_c{c:g}_{m}.txt"


def make_sweep(folder: str | Path, *, causes: dict | list | tuple = (), chain: dict | None = None,
               quantity: str = "acceleration", grid: list | None = None, seed: int = 0,
               noise: tuple[float, float] = DEFAULT_NOISE, periods: int = DEFAULT_PERIODS) -> dict:
    """Write the sweep folder; returns the truth (see the module docstring)."""
    chain = dict(chain or {})
    if quantity not in export.UNITS:
        raise ValueError(f"quantity {quantity!r} is not one of {', '.join(export.UNITS)}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    points = list(grid or globals()["grid"]())
    effects = resolve(causes, seed)
    own = own_parameters(effects)
    gain = own.pop("gain", 1.0)
    delay = own.pop("delay", 0.0)
    assert not set(own) & set(MEASUREMENT_SIDE)
    physics = Physics().with_(**own)
    rng = np.random.default_rng([seed, 11])
    fs = float(chain.get("sample_rate", SAMPLE_RATE))
    ppm = float(chain.get("clock_ppm", 0.0))
    longest = max(run_samples(f, periods) for f, _, _ in points) * physics.Ts
    extra = 1e-3 * float(chain.get("trigger_delay_ms", 0.0)) + longest * abs(ppm) * 1e-6 + 2.0 / fs
    sim = simulate(points, physics, periods=periods, dac=chain.get("dac"), rng=rng, extra_s=extra)
    hit = [i for i in range(len(points)) if sim.traj.end_stop[i]]
    if hit:
        raise ValueError(f"end stop reached in runs {[points[i] for i in hit]} (spec §4: not a result)")
    unit = chain.get("unit", export.DEFAULT_UNIT[quantity])
    signal = {"acceleration": sim.traj.a, "velocity": sim.traj.v, "displacement": sim.traj.x}[quantity]
    rows, runs = [], []
    for i, (f, c, m) in enumerate(points):
        values, info = ch.record(sim.traj.t[:, i], signal[:, i], quantity=quantity, duration=float(sim.durations[i]),
                                 sample_rate=fs, chain=chain, gain=gain, delay=delay, rng=rng,
                                 run_phase=float(rng.uniform(0, 2 * math.pi)), noise=noise)
        name = _file_name(i, f, c, m)
        text = export.export_text(values, quantity=quantity, unit=unit, sample_rate=fs,
                                  comment=f"f={f:g} Hz c={c:g} % valves={m}", measurement_id=i + 1,
                                  trigger_delay_ms=float(chain.get("trigger_delay_ms", 0.0)),
                                  decimal=chain.get("decimal", ","), newline=chain.get("newline", "\r\n"),
                                  time_column=chain.get("time_column", True))
        export.write_export(folder / name, text, chain.get("encoding", "utf-8"))
        rows.append((name, f, c, m, periods))
        runs.append({"file": name, "frequency_hz": f, "command_pct": c, "valves": m, "dac_phase_s": sim.dac_phases[i], **info})
    export.write_manifest(folder, rows)
    names = list(causes) if not isinstance(causes, dict) else list(causes.keys())
    return {"causes": names, "effects": effects, "chain": chain, "quantity": quantity, "unit": unit, "seed": seed,
            "noise": {"relative": noise[0], "absolute": noise[1]}, "periods": periods, "sample_rate_hz": fs,
            "runs": runs}
