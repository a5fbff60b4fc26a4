"""Does the independent generator (tests/independent) put the same effect into a sweep as rig/model predicts?

``python -m bench.independent_vs_model [--points small|wide]``: for each cause of the catalogue at
a fixed mid-range magnitude, the change of harmonic 1 over the baseline (amplitude in %, phase in
degrees) in the generator's noiseless acceleration record (read back by rig's parser, fitted by
the generator's own fit) and in rig.model's simulate_batch, on 8 and 50 Hz x 30 and 100 % x both
modes, and the worst difference between the two. A large difference is a disagreement about the
physics (or its reading of the spec), not a diagnosis fault: look at it before blaming the
diagnosis for a miss on the independent source.

``python -m bench.independent_vs_model --absolute [--quantity Q] [--dac PHASE_S]`` instead compares
harmonic 1 itself on the small grid (8, 20, 35, 50 Hz x 30, 100 % x both modes): the generator's
noiseless record read and fitted by rig (``ExportRecord.harmonics``, what the diagnosis uses)
against ``simulate_batch``; with ``--dac`` both have the SM332 stage (0.8 ms, 2 channels), the
generator's module at the given phase (the project's model takes 0.1 ms) or, with ``--dac free``,
at a phase drawn per run.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.diagnose.load import load_sweep  # noqa: E402
from rig.model import load_params  # noqa: E402
from rig.model.simulate import run_spec, simulate_batch  # noqa: E402
from tests.independent import grid, make_sweep  # noqa: E402
from tests.independent import harmonics as H  # noqa: E402
from tests.independent.causes import CAUSES  # noqa: E402

MAGNITUDES = {
    "valve_dynamics": {"valve_time_constant": 2e-3}, "valve_mismatch": {"valve2_gain_ratio": 0.8},
    "overlap": {"spool_overlap": 5e-5}, "leakage": {"leakage_coefficient": 4e-12},
    "friction": {"coulomb_friction": 200.0}, "supply_droop": {"pump_flow": 2.75e-4},
    "junction_loss": {"junction_loss": 0.5}, "bulk_modulus": {"bulk_modulus": 3.5e8},
    "sensor_gain": {"sensor_gain": 0.93}, "valve2_lag": {"valve2_lag": 2e-3},
    "measurement_delay": {"measurement_delay": 1e-3},
    "external_load": {"load_stiffness": 2e6, "load_mass": 10.0}, "tank_pressure": {"tank_pressure": 5e5},
    "supply_pressure": {"supply_pressure": 6.3e6},
}


def _generator_h1(points, causes: dict, tmp: Path) -> list[complex]:
    make_sweep(tmp, causes=causes, grid=points, noise=(0.0, 0.0), seed=0)
    out = []
    for r in load_sweep(tmp):
        dur = round(r.periods / (r.frequency_hz * 1e-3)) * 1e-3
        rec = r.record
        out.append(complex(H.fit(rec.t, rec.values, r.frequency_hz, dur, r.periods, rec.quantity, rec.sample_rate_hz)[0]))
    return out


def _model_h1(points, effects: dict) -> list[complex]:
    p = load_params(overrides={"output_conversion_time": 0.0, **effects})
    hs = simulate_batch([run_spec(p, f, c, m) for f, c, m in points])
    return [h.amplitude(1) * complex(math.cos(math.radians(h.phase_deg(1))), math.sin(math.radians(h.phase_deg(1))))
            for h in hs]


def _c(h) -> complex:
    return h.amplitude(1) * complex(math.cos(math.radians(h.phase_deg(1))), math.sin(math.radians(h.phase_deg(1))))


def absolute(quantity: str, dac: str | None) -> None:
    points = grid(frequencies=(8, 20, 35, 50), commands=(30, 100))
    chain = {}
    over = {"output_conversion_time": 0.0}
    if dac is not None:
        chain = {"dac": {"conversion_time": 8e-4, "channels": 2, "phase": None if dac == "free" else float(dac)}}
        over = {"output_conversion_time": 8e-4, "output_channels": 2}
    m = [_c(h) for h in simulate_batch([run_spec(load_params(overrides=over), f, c, md) for f, c, md in points])]
    with tempfile.TemporaryDirectory() as tmp:
        make_sweep(Path(tmp) / "s", grid=points, noise=(0.0, 0.0), chain=chain, quantity=quantity, seed=1)
        g = []
        for r in load_sweep(Path(tmp) / "s"):
            dur = round(r.periods / (r.frequency_hz * 1e-3)) * 1e-3
            g.append(_c(r.record.harmonics(r.frequency_hz, dur, r.periods)))
    print(f"{quantity} record, D/A {dac or 'ideal hold'}: generator over rig.model, harmonic 1")
    print("| f [Hz] | c [%] | mode | amplitude [%] | phase [deg] |")
    print("|---|---|---|---|---|")
    for (f, c, md), gi, mi in zip(points, g, m):
        r = gi / mi
        print(f"| {f:g} | {c:g} | {md} | {100 * (abs(r) - 1):+.3f} | {math.degrees(np.angle(r)):+.3f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.independent_vs_model")
    ap.add_argument("--points", choices=("small", "wide"), default="small")
    ap.add_argument("--causes", nargs="*", default=None)
    ap.add_argument("--absolute", action="store_true", help="compare harmonic 1 itself, not each cause's change")
    ap.add_argument("--quantity", choices=("acceleration", "velocity", "displacement"), default="acceleration")
    ap.add_argument("--dac", default=None, help="with --absolute: the SM332 stage on both sides; the generator's "
                    "module phase in s, or 'free' (drawn per run)")
    a = ap.parse_args(argv)
    if a.absolute:
        absolute(a.quantity, a.dac)
        return 0
    points = grid(frequencies=(8, 50), commands=(30, 100)) if a.points == "small" else grid(frequencies=(5, 20, 50), commands=(20, 60, 100))
    with tempfile.TemporaryDirectory() as tmp:
        g0 = _generator_h1(points, {}, Path(tmp) / "base")
        m0 = _model_h1(points, {})
        print("| cause | magnitude | generator: h1 change (%, deg), range | rig.model: h1 change, range | worst difference (%, deg) |")
        print("|---|---|---|---|---|")
        for name in a.causes or CAUSES:
            eff = MAGNITUDES[name]
            g = np.array(_generator_h1(points, {name: eff}, Path(tmp) / name)) / np.array(g0)
            m = np.array(_model_h1(points, eff)) / np.array(m0)

            def rng(r):
                amp, ph = 100 * (np.abs(r) - 1), np.degrees(np.angle(r))
                return f"{amp.min():+.2f}…{amp.max():+.2f} %, {ph.min():+.2f}…{ph.max():+.2f}°"

            d_amp = np.max(np.abs(100 * (np.abs(g) - np.abs(m)) / np.abs(m)))
            d_ph = np.max(np.abs(np.degrees(np.angle(g / m))))
            mag = ", ".join(f"{k}={v:g}" for k, v in eff.items())
            print(f"| {name} | {mag} | {rng(g)} | {rng(m)} | {d_amp:.3f} %, {d_ph:.3f}° |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
