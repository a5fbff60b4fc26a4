"""``rig import DIR``: validate a sweep folder and print its per-point table."""

from __future__ import annotations

import argparse
import math
import sys

from rig.model.params import load_params
from rig.vibxpert.sweep_folder import MANIFEST, PointReport, point_reports, read_sweep


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "import",
        help="validate a sweep folder (sweep.csv + VIBXPERT exports) and print its per-point metrics",
        description=(
            "Read every file a sweep folder's sweep.csv lists, check it against the export rules, "
            "and print one row per point: frequency, command, which runs are present, measured "
            "amplitudes, improvement and peak bias gain. Any bad file is an error (exit 2)."
        ),
    )
    p.add_argument("folder", metavar="DIR", help="the sweep folder")
    p.add_argument("--config", default=None, help="rig config file (for the PLC period); default: the bundled one")
    p.add_argument(
        "--require-complete",
        action="store_true",
        help="exit 1 if any point lacks its single or dual run",
    )
    p.set_defaults(func=run)


def _num(x: float, fmt: str) -> str:
    return format(x, fmt) if math.isfinite(x) else str(x)


def format_table(reports: list[PointReport]) -> str:
    head = (
        f"{'f [Hz]':>8}  {'c [%]':>6}  {'single':<7}{'dual':<7}"
        f"{'a_single [mm]':>14}  {'a_dual [mm]':>12}  {'improvement [%]':>16}  {'peak bias gain':>15}"
    )
    rows = [head, "-" * len(head)]
    for r in reports:
        s = "yes" if r.single else "MISSING"
        d = "yes" if r.dual else "MISSING"
        if r.metrics is not None:
            m = r.metrics
            tail = (
                f"{_num(m.amp_single_mm, '.4f'):>14}  {_num(m.amp_dual_mm, '.4f'):>12}  "
                f"{_num(m.improvement * 100, '+.2f'):>16}  {_num(m.peak_bias_gain, '.4f'):>15}"
            )
        else:
            tail = f"{'incomplete: no ' + ' and no '.join(r.missing) + ' run':>63}"
        rows.append(f"{r.frequency_hz:>8g}  {r.command_pct:>6g}  {s:<7}{d:<7}{tail}")
    return "\n".join(rows)


def run(args: argparse.Namespace) -> int:
    plc_period = load_params(args.config).plc_period
    sweep = read_sweep(args.folder)
    reports = point_reports(sweep, plc_period)
    incomplete = [r for r in reports if not r.complete]
    print(f"{sweep.folder}: {len(sweep.runs)} runs, {len(reports)} points ({len(reports) - len(incomplete)} complete)")
    print(format_table(reports))
    if sweep.unlisted:
        print(
            f"note: {len(sweep.unlisted)} file(s) in the folder are not listed in {MANIFEST} and were not read: "
            + ", ".join(sweep.unlisted),
            file=sys.stderr,
        )
    if incomplete:
        print(
            f"note: {len(incomplete)} point(s) are incomplete; their bias gain cannot be computed",
            file=sys.stderr,
        )
        if args.require_complete:
            return 1
    return 0
