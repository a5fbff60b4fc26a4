"""``rig simulate`` and ``rig paper``."""

from __future__ import annotations

import json
import sys

from rig.errors import ConfigError
from rig.model.metrics import point_metrics
from rig.model.params import load_params
from rig.model.simulate import Mode, run_spec, simulate_batch
from rig.model.table import SETTLING_PERIODS


def parse_assignments(items: list[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--set {item!r}: expected NAME=VALUE")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--set {item!r}: value {value!r} is not a number") from None
    return out


def _harmonics_row(h) -> dict:
    return {
        "h1_amp_mm": h.amplitude(1) * 1e3,
        "h1_phase_deg": h.phase_deg(1),
        "h2_amp_mm": h.amplitude(2) * 1e3,
        "h3_amp_mm": h.amplitude(3) * 1e3,
    }


# The service's sweeps allow the same (rig.sweep.request); more would only fill memory.
MAX_PERIODS = 200


def cmd_simulate(args) -> int:
    if not SETTLING_PERIODS < args.periods <= MAX_PERIODS:
        raise ConfigError(f"--periods {args.periods} must be {SETTLING_PERIODS + 1}..{MAX_PERIODS} "
                          f"({SETTLING_PERIODS} of them settle)")
    params = load_params(args.config)
    model: dict[str, float] = {}
    if args.model:  # a model overlay (rig diagnose --save-model); --set still goes on top
        from rig.model.overlay import load_overlay

        params, model = load_overlay(params, args.model)
    params = params.with_updates(**parse_assignments(args.set)) if args.set else params
    modes = [Mode(args.valves)] if args.valves else list(Mode)
    specs = [run_spec(params, args.frequency, args.command, m, args.periods) for m in modes]
    hs = dict(zip(modes, simulate_batch(specs)))
    out = {
        "frequency_hz": args.frequency,
        "command_pct": args.command,
        "periods": args.periods,
        "set": parse_assignments(args.set),
        "model": {"file": args.model, "parameters": model} if args.model else None,
        "runs": {m.value: _harmonics_row(h) for m, h in hs.items()},
    }
    if Mode.single in hs and Mode.dual in hs:
        out["metrics"] = point_metrics(hs[Mode.single], hs[Mode.dual]).summary()
    if Mode.single in hs and Mode.ideal in hs:
        out["metrics_ideal"] = point_metrics(hs[Mode.single], hs[Mode.ideal]).summary()
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0
    print(f"{args.frequency:g} Hz, {args.command:g} % command, {args.periods} periods")
    print(f"{'run':8s} {'h1 [mm]':>10s} {'phase [°]':>10s} {'h2 [mm]':>10s} {'h3 [mm]':>10s}")
    for name, row in out["runs"].items():
        print(f"{name:8s} {row['h1_amp_mm']:10.5f} {row['h1_phase_deg']:10.3f} {row['h2_amp_mm']:10.5f} {row['h3_amp_mm']:10.5f}")
    if "metrics" in out:
        m = out["metrics"]
        print(f"amplitude single {m['amp_single_mm']:.5f} mm, dual {m['amp_dual_mm']:.5f} mm, "
              f"improvement {m['improvement'] * 100:.2f} %, peak bias gain {m['peak_bias_gain']:.4f}")
    return 0


def cmd_paper(args) -> int:
    from rig.model.paper import paper_grid, paper_report, plot_paper

    params = load_params(args.config, parse_assignments(args.set))
    results = paper_grid(params)
    report = paper_report(results)
    if args.plot:
        plot_paper(results, args.plot)
        print(f"plot written to {args.plot}", file=sys.stderr)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
        return 0
    print(f"{'f [Hz]':>6s} {'c [%]':>5s} {'single [mm]':>11s} {'dual [mm]':>9s} {'improv.':>8s} {'peak bias':>9s}")
    for p in report["points"]:
        print(f"{p['frequency_hz']:6g} {p['command_pct']:5g} {p['amp_single_mm']:11.4f} {p['amp_dual_mm']:9.4f} "
              f"{p['improvement'] * 100:7.1f}% {p['peak_bias_gain']:9.4f}")
    print("\nPaper vs this model:")
    for c in report["paper_comparison"]:
        print(f"  {c['figure']:8s} {c['quantity']:40s} paper {c['paper'][0]:+.2f}…{c['paper'][1]:+.2f}  "
              f"ours {c['ours'][0]:+.3f}…{c['ours'][1]:+.3f}  ({c['where']})")
    return 0


def register(sub) -> None:
    common = dict(help="config file (default: config/rig.toml)")
    p = sub.add_parser("simulate", help="simulate one point with the model")
    p.add_argument("--frequency", type=float, required=True, metavar="HZ")
    p.add_argument("--command", type=float, required=True, metavar="PCT")
    p.add_argument("--valves", choices=[m.value for m in Mode], help="one run only (default: all three)")
    p.add_argument("--periods", type=int, default=8)
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (name or symbol)")
    p.add_argument("--config", **common)
    p.add_argument("--model", metavar="FILE.toml", help="a model overlay on the config (rig diagnose --save-model)")
    p.add_argument("--json", action="store_true", help="JSON on stdout")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("paper", help="the paper grid, its figures' slices and the comparison with the paper")
    p.add_argument("--json", action="store_true", help="JSON on stdout only")
    p.add_argument("--plot", metavar="FILE.png")
    p.add_argument("--set", action="append", metavar="NAME=VALUE")
    p.add_argument("--config", **common)
    p.set_defaults(func=cmd_paper)
