"""``rig study envelope`` and ``rig study sensitivity``.

Both check every option (fields, ranges, values RigParams rejects, output files, the scheduler)
before the first run, show progress on stderr and run on the local cores or, with ``--cluster
tcp://HOST:8786`` or $RIG_DASK_SCHEDULER, on a Dask cluster (rig.model.executor).
"""

from __future__ import annotations

import shlex
import sys

from rig.errors import ConfigError
from rig.model.cli import parse_assignments
from rig.model.params import load_params
from rig.model.simulate import DEFAULT_SUBSTEPS


def _executor(args):
    from rig.model.executor import make_executor

    return make_executor(args.cluster)


def _command_line() -> str:
    return "rig " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""


def _periods(args) -> None:
    if args.periods < 5:
        raise ConfigError(f"--periods {args.periods}: need at least 5 (4 settle, the rest are analysed)")
    if not 1 <= args.substeps <= 1000:
        raise ConfigError(f"--substeps {args.substeps}: must be 1..1000")


def cmd_envelope(args) -> int:
    from rig.study.envelope import envelope
    from rig.study.report import check_report, envelope_axes, envelope_report
    from rig.study.spec import check_axes, parse_grid_axis, parse_numbers
    from rig.study.table_out import check_output, write_table

    base = load_params(args.config, parse_assignments(args.set))
    axes = [parse_grid_axis(v) for v in args.vary or []]
    check_axes(axes)
    freqs = parse_numbers(args.frequencies, "--frequencies", 0, 1e4, "Hz")
    cmds = parse_numbers(args.commands, "--commands", 0, 100, "%")
    _periods(args)
    out = check_output(args.out)
    check_report(args.report)
    plot_axes = envelope_axes([a.name for a in axes], args.axes.split(",") if args.axes else None)
    with _executor(args) as ex:
        res = envelope(base, axes, freqs, cmds, ex, args.periods, args.substeps)
    write_table(out, res.columns, res.rows())
    print(f"{len(res.status)} rows written to {out}" + (f" ({res.failed} without metrics: see status)" if res.failed else ""),
          file=sys.stderr)
    if args.report:
        envelope_report(res, args.report, plot_axes, args.threshold, _command_line())
        print(f"report written to {args.report}", file=sys.stderr)
    return 0


def cmd_sensitivity(args) -> int:
    from rig.study.report import check_report, sensitivity_report
    from rig.study.sensitivity import sensitivity
    from rig.study.spec import check_axes, parse_points, parse_range
    from rig.study.table_out import check_output, write_table

    base = load_params(args.config, parse_assignments(args.set))
    axes = [parse_range(v) for v in args.vary or []]
    check_axes(axes)
    points = parse_points(args.at or [])
    _periods(args)
    out = check_output(args.out)
    check_report(args.report)
    with _executor(args) as ex:
        res = sensitivity(base, axes, points, args.samples, ex, args.method, args.seed, args.resamples,
                          args.conf, args.levels, args.periods, args.substeps)
    write_table(out, res.columns, res.rows())
    print(f"{len(res.rows())} indices written to {out}", file=sys.stderr)
    if args.report:
        sensitivity_report(res, args.report, _command_line())
        print(f"report written to {args.report}", file=sys.stderr)
    return 0


def _common(p) -> None:
    p.add_argument("--out", required=True, metavar="FILE.csv|FILE.parquet", help="result table (by suffix)")
    p.add_argument("--report", metavar="FILE.html", help="offline HTML report (plotly inlined)")
    p.add_argument("--cluster", metavar="tcp://HOST:8786",
                   help="Dask scheduler (default: $RIG_DASK_SCHEDULER, else the local cores)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="base parameter (name or symbol)")
    p.add_argument("--config", help="config file (default: config/rig.toml)")
    p.add_argument("--periods", type=int, default=8, help="periods per run (default 8)")
    p.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS, help=f"RK4 substeps per PLC sample (default {DEFAULT_SUBSTEPS})")


def register(sub) -> None:
    study = sub.add_parser("study", help="model studies: operating envelope, global sensitivity")
    ss = study.add_subparsers(dest="study_command", metavar="STUDY", required=True)

    p = ss.add_parser("envelope", help="grid over RigParams fields × frequencies × commands, single and dual")
    p.add_argument("--vary", action="append", metavar="NAME=LO:HI:N", required=True,
                   help="a RigParams field (or symbol): N values from LO to HI, or NAME=V1,V2,...; repeatable")
    p.add_argument("--frequencies", required=True, metavar="F1,F2,...", help="Hz")
    p.add_argument("--commands", required=True, metavar="C1,C2,...", help="%% of full command")
    p.add_argument("--axes", metavar="X,Y", help="report heatmap axes (default: the first two varied fields)")
    p.add_argument("--threshold", type=float, default=10.0, metavar="PCT",
                   help="report the region where the improvement is at least PCT %% (default 10)")
    _common(p)
    p.set_defaults(func=cmd_envelope)

    p = ss.add_parser("sensitivity", help="Sobol or Morris indices of peak bias gain and improvement")
    p.add_argument("--vary", action="append", metavar="NAME=LO:HI", required=True,
                   help="a RigParams field (or symbol), uniform over LO..HI; repeatable")
    p.add_argument("--at", action="append", metavar="F:C", required=True,
                   help="frequency Hz : command %% (e.g. 20:100); repeatable or comma-separated")
    p.add_argument("--samples", type=int, required=True, metavar="N",
                   help="Sobol: base sample N (power of 2; N(D+2) sets); Morris: trajectories (N(D+1) sets)")
    p.add_argument("--method", choices=("sobol", "morris"), default="sobol")
    p.add_argument("--seed", type=int, default=0, help="sampling and bootstrap seed (default 0)")
    p.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples (default 1000)")
    p.add_argument("--conf", type=float, default=0.95, help="confidence level of the intervals (default 0.95)")
    p.add_argument("--levels", type=int, default=4, help="Morris grid levels (default 4)")
    _common(p)
    p.set_defaults(func=cmd_sensitivity)
