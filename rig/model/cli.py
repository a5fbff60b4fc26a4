"""``rig simulate`` and ``rig paper``."""

from __future__ import annotations

import json
import sys

from rig.errors import ConfigError
from rig.model.metrics import point_metrics
from rig.model.params import TEE_EPS_MAX, canonical_name, check_range, load_params
from rig.model.simulate import Mode, run_spec, simulate_batch
from rig.model.table import SETTLING_PERIODS
from rig.model.tee import combine


def parse_assignments(items: list[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--set {item!r}: expected NAME=VALUE")
        try:
            x = float(value)
        except ValueError:
            raise ConfigError(f"--set {item!r}: value {value!r} is not a number") from None
        # a value in the wrong unit (6 for 6 MPa) is refused here, with the unit and the range
        check_range(canonical_name(name), x, f"--set {item!r}")
        out[name.strip()] = x
    return out


def _harmonics_row(h) -> dict:
    return {
        "h1_amp_mm": h.amplitude(1) * 1e3,
        "h1_phase_deg": h.phase_deg(1),
        "h2_amp_mm": h.amplitude(2) * 1e3,
        "h3_amp_mm": h.amplitude(3) * 1e3,
        "tee": h.tee.as_dict(),
    }


# The service's sweeps allow the same (rig.protocol.request); more would only fill memory.
MAX_PERIODS = 200


def _output_stage_effect(params, hs, args) -> dict:
    """The SM332 output stage of ``params`` and, unless it is the ideal hold, what it changes
    against the ideal hold in each run (the same runs simulated with output_conversion_time = 0)."""
    import math

    from rig.model import output_stage

    out: dict = {"ideal": output_stage.is_ideal(params), "conversion_time_s": params.output_conversion_time,
                 "channels": params.output_channels, "module_cycle_ms": output_stage.module_cycle(params) * 1e3}
    if out["ideal"]:
        return out
    ideal = params.with_updates(output_conversion_time=0.0)
    ref = simulate_batch([run_spec(ideal, args.frequency, args.command, m, args.periods) for m in hs])
    rows = {}
    for (m, h), h0 in zip(hs.items(), ref):
        ratio = h.coeffs[0] / h0.coeffs[0]
        phase = math.degrees(math.atan2(ratio.imag, ratio.real))
        rows[m.value] = {"extra_delay_ms": -phase / 360.0 / args.frequency * 1e3, "phase_deg": phase,
                         "amplitude_ratio": abs(ratio)}
    out["vs_ideal_hold"] = rows
    return out


def cmd_simulate(args) -> int:
    if args.command is None and args.amplitude_mm is None:
        raise ConfigError("give --command PCT or --amplitude-mm MM")
    if not SETTLING_PERIODS < args.periods <= MAX_PERIODS:
        raise ConfigError(f"--periods {args.periods} must be {SETTLING_PERIODS + 1}..{MAX_PERIODS} "
                          f"({SETTLING_PERIODS} of them settle)")
    params = load_params(args.config)
    model: dict[str, float] = {}
    if args.model:  # a model overlay (rig diagnose --save-model); --set still goes on top
        from rig.model.overlay import load_overlay

        params, model = load_overlay(params, args.model)
    params = params.with_updates(**parse_assignments(args.set)) if args.set else params
    target = None
    if args.amplitude_mm is not None:
        target = _target_plan(params, args)
        args.command = target.command_pct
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
        "target": None if target is None else target.as_dict(),
        "tee": combine([h.tee for h in hs.values()]).as_dict(),
    }
    if Mode.single in hs and Mode.dual in hs:
        out["metrics"] = point_metrics(hs[Mode.single], hs[Mode.dual]).summary()
    if Mode.single in hs and Mode.ideal in hs:
        out["metrics_ideal"] = point_metrics(hs[Mode.single], hs[Mode.ideal]).summary()
    out["output_stage"] = _output_stage_effect(params, hs, args)
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0
    if target is not None:
        print(f"target {target.amplitude_mm:g} mm ({target.mode}) at {target.frequency_hz:g} Hz: "
              f"{target.command_pct:.3f} % command (the model predicts {target.predicted_mm:.5f} mm; "
              f"at most {target.reachable_mm:.4g} mm at 100 %); chamber pressures "
              f"{target.chamber_pressure_mpa[0]:.2f}–{target.chamber_pressure_mpa[1]:.2f} MPa, "
              f"peak flow {target.peak_flow_l_min:.3g} L/min")
    print(f"{args.frequency:g} Hz, {args.command:g} % command, {args.periods} periods")
    print(f"{'run':8s} {'h1 [mm]':>10s} {'phase [°]':>10s} {'h2 [mm]':>10s} {'h3 [mm]':>10s} {'tee eps':>8s} {'head':>6s}")
    for name, row in out["runs"].items():
        tee = row["tee"]
        mark = "" if tee["credible"] or name == Mode.ideal.value else "  beyond the credible tee"
        print(f"{name:8s} {row['h1_amp_mm']:10.5f} {row['h1_phase_deg']:10.3f} {row['h2_amp_mm']:10.5f} "
              f"{row['h3_amp_mm']:10.5f} {tee['tee_eps']:8.3f} {tee['tee_head']:6.3f}{mark}")
    tee = out["tee"]
    print(f"tee credibility: largest eps {tee['tee_eps']:.3f} (credible <= {tee['eps_credible']:g}, refused > "
          f"{TEE_EPS_MAX:g}), main-pipe velocity head {tee['tee_head']:.3f} of p_s - p_j (credible <= "
          f"{tee['head_credible']:g}): " + ("credible" if tee["credible"] else "beyond the credible range: " + "; ".join(tee["flags"])))
    st = out["output_stage"]
    if st["ideal"]:
        print("output stage: ideal simultaneous hold at plc_period")
    else:
        print(f"output stage: SM332, {st['channels']} channels x {st['conversion_time_s'] * 1e3:g} ms, "
              f"module cycle {st['module_cycle_ms']:g} ms; against the ideal hold:")
        for name, row in st["vs_ideal_hold"].items():
            print(f"  {name:8s} delay {row['extra_delay_ms']:+.3f} ms ({row['phase_deg']:+.2f}°), "
                  f"amplitude x {row['amplitude_ratio']:.4f}")
    if "metrics" in out:
        m = out["metrics"]
        print(f"amplitude single {m['amp_single_mm']:.5f} mm, dual {m['amp_dual_mm']:.5f} mm, "
              f"improvement {m['improvement'] * 100:.2f} %, peak bias gain {m['peak_bias_gain']:.4f}")
    return 0


def _target_plan(params, args):
    from rig.model.target import Unreachable, plan

    if args.command is not None:
        raise ConfigError("--command and --amplitude-mm: give one of them (the command is what --amplitude-mm finds)")
    if args.valves == Mode.ideal.value:
        raise ConfigError("--amplitude-mm with --valves ideal: a target is reached on the rig, single or dual")
    if not (0 < args.amplitude_mm < 1e3):
        raise ConfigError(f"--amplitude-mm {args.amplitude_mm:g}: must be a positive displacement amplitude in mm")
    try:
        return plan(params, args.frequency, args.amplitude_mm, args.valves or Mode.dual.value, args.periods)
    except Unreachable as err:
        raise ConfigError(f"--amplitude-mm {args.amplitude_mm:g}: unreachable ({err.limit}): {err}") from None


def cmd_paper(args) -> int:
    from rig.model.paper import paper_grid, paper_report, paper_variant_params, plot_paper

    params = load_params(args.config, parse_assignments(args.set))
    results = paper_grid(params)
    vparams = paper_variant_params(params)
    variant = paper_grid(vparams)
    report = paper_report(results, variant, vparams)
    if args.plot:
        plot_paper(results, args.plot)
        print(f"plot written to {args.plot}", file=sys.stderr)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
        return 0
    pv = report["paper_variant"]
    print(f"{'':12s} {'baseline (spec §3 tee)':>40s}   {'paper variant':>19s}")
    print(f"{'f [Hz]':>6s} {'c [%]':>5s} {'single [mm]':>11s} {'dual [mm]':>9s} {'improv.':>8s} {'peak bias':>9s}"
          f"   {'improv.':>8s} {'peak bias':>9s}")
    for p, q in zip(report["points"], pv["points"]):
        flag = "  cavitated" if p["cavitated"] or q["cavitated"] else ""
        print(f"{p['frequency_hz']:6g} {p['command_pct']:5g} {p['amp_single_mm']:11.4f} {p['amp_dual_mm']:9.4f} "
              f"{p['improvement'] * 100:7.1f}% {p['peak_bias_gain']:9.4f}   {q['improvement'] * 100:7.1f}% "
              f"{q['peak_bias_gain']:9.4f}{flag}")
    from rig.model.paper import flag_text

    print("\nPaper vs the two models (MISS: outside the tolerance):")
    print(f"  {'':49s} {'paper':>12s}   {'baseline':>15s}      {'paper variant':>15s}")
    for c, v in zip(report["paper_comparison"], pv["paper_comparison"]):
        tol = f"±{c['tolerance']:g}" if not c["test"].startswith("inside") else "inside"
        print(f"  {c['figure']:8s} {c['quantity']:40s} {c['paper'][0]:+.2f}…{c['paper'][1]:+.2f} {tol:>6s}  "
              f"{c['ours'][0]:+.3f}…{c['ours'][1]:+.3f} {flag_text(c):24s} "
              f"{v['ours'][0]:+.3f}…{v['ours'][1]:+.3f} {flag_text(v):24s} ({c['where']})")
    for name, rep in (("the baseline", report), ("the paper variant", pv)):
        misses = [c for c in rep["paper_comparison"] if not c["agrees"]]
        if misses:
            print(f"{len(misses)} of {len(rep['paper_comparison'])} comparisons miss the paper with {name} "
                  f"({', '.join(c['figure'] + ' ' + c['quantity'] for c in misses)})")
    print("docs/model.md, \"Where the spec and the paper disagree with the model\", says why")
    par = pv["parameters"]
    print(f"\nPaper variant: {pv['formulation']}.")
    for name, d in par.items():
        print(f"  {name} = {d['value']:g} {d['unit']}: {d['source']}")
    print(f"  tee ratio eps at full opening: baseline {params.tee_epsilon:.3f}, variant {pv['tee_epsilon']:.3f} "
          "(credible to 0.25, refused beyond 0.5; docs/model.md)")
    cav = report["cavitated_points"] + pv["cavitated_points"]
    if cav:
        print(f"  {cav} point(s) cavitated: their numbers are set by the cavitation law (docs/model.md)")
    return 0


def register(sub) -> None:
    common = dict(help="config file (default: config/rig.toml)")
    p = sub.add_parser("simulate", help="simulate one point with the model")
    p.add_argument("--frequency", type=float, required=True, metavar="HZ")
    p.add_argument("--command", type=float, metavar="PCT", help="valve command (or --amplitude-mm)")
    p.add_argument("--amplitude-mm", type=float, metavar="MM",
                   help="target harmonic-1 displacement amplitude: the model finds the command that reaches it "
                        "(with --valves single or dual; default dual), or says which limit it is beyond")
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
