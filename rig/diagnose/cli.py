"""``rig diagnose DIR [--json] [--report FILE.html] [--config PATH]``."""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger("rig.diagnose")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "diagnose",
        help="find which model extension (model.md §6) explains a measured sweep",
        description=(
            "Compare every run of a sweep folder with the baseline model, fit each extension of "
            "model.md §6 by simulating the runs, validate by leaving one frequency out and name the "
            "cause (or none). Exit 0 for a diagnosis (none included), 2 for unusable data."
        ),
    )
    p.add_argument("folder", metavar="DIR", help="the sweep folder (sweep.csv + VIBXPERT exports)")
    p.add_argument("--json", action="store_true", help="print only the diagnosis as JSON on stdout")
    p.add_argument("--report", metavar="FILE.html", default=None, help="also write a standalone HTML report")
    p.add_argument("--config", metavar="PATH", default=None, help="rig config file (the baseline); default: the bundled one")
    p.add_argument("--cause", action="append", default=None, metavar="NAME",
                   help="restrict the candidates to this cause (repeatable); default: all of §6")
    p.set_defaults(func=run)


def _human(d) -> str:
    out = [f"cause: {d.cause}"]
    for name, v in d.parameters.items():
        lo, hi = d.interval[name]
        info = d.parameter_info.get(name, {})
        out.append(f"  {name} ({info.get('symbol', '')}) = {v:.4g} {info.get('unit', '')}  95 % interval [{lo:.4g}, {hi:.4g}]")
    out.append(f"decision: {d.decision['rule']}")
    out.append(f"validated error reduction: {d.gain['error_reduction_pct']:.1f} %")
    out.append("")
    out.append(f"{'rank':>4}  {'cause':<15} {'value':>11} {'95 % interval':>25} {'validated':>10} {'reduction':>10} {'BIC':>9}  status")
    for c in d.candidates:
        lo, hi = c["interval"]
        out.append(f"{c['rank']:>4}  {c['cause']:<15} {c['value']:>11.4g} [{lo:>10.4g}, {hi:>10.4g}] "
                   f"{c['validated_error']:>10.3g} {c['validated_reduction_pct']:>9.1f}% {c['bic']:>9.1f}  {c['status']}")
    out.append("")
    out.append(d.summary)
    t = d.timing
    out.append("")
    out.append(f"time: {t['total_s']:.1f} s, {t['model_runs']} model runs; per candidate: "
               + ", ".join(f"{k} {v:.2f} s" for k, v in t["per_candidate_s"].items()))
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    from rig.diagnose.diagnosis import diagnose
    from rig.diagnose.load import load_sweep
    from rig.model.params import load_params

    if not logging.getLogger().handlers:
        logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(message)s")
    params = load_params(args.config)
    log.info("reading %s", args.folder)
    runs = load_sweep(args.folder)
    log.info("diagnosing %d runs", len(runs))
    d = diagnose(runs, params, causes=args.cause)
    log.info("cause: %s (%.1f s)", d.cause, d.timing["total_s"])
    if args.report:
        from rig.diagnose.report import write_report

        path = write_report(d, args.report, title=f"Diagnosis of {args.folder}")
        log.info("report written to %s", path)
    if args.json:
        sys.stdout.write(json.dumps(d.to_dict(), indent=2, allow_nan=False) + "\n")
    else:
        sys.stdout.write(_human(d) + "\n")
    return 0
