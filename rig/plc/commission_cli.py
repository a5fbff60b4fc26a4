"""``rig commission --plc HOST[:PORT] [--export-dir DIR] [--yes] [--report FILE.html] [--json]``."""

from __future__ import annotations

import sys
from pathlib import Path

from rig.errors import ConfigError, RigError
from rig.plc import interface as I


def parse_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, I.DEFAULT_PORT
    if not host or not (port.isascii() and port.isdigit() and len(port) <= 5) or not 1 <= int(port) <= 65535:
        raise ConfigError(f"--plc {text!r} must be HOST or HOST:PORT with a port 1..65535")
    return host, int(port)


def register(sub) -> None:
    p = sub.add_parser("commission", help="check a real rig stage by stage: PLC, program, watchdog, e-stop, valves, end stops and homing")
    p.add_argument("--plc", required=True, metavar="HOST[:PORT]", help="the CPU 314 (port 102 unless given)")
    p.add_argument("--rack", type=int, default=I.RACK)
    p.add_argument("--slot", type=int, default=I.SLOT)
    p.add_argument("--export-dir", metavar="DIR", help="where the VIBXPERT exports arrive (needed by the valve stage)")
    p.add_argument("--config", metavar="FILE", help="model configuration (the baseline the valves are compared with)")
    p.add_argument("--yes", action="store_true", help="do not ask before the stages that move the piston")
    p.add_argument("--report", metavar="FILE.html", help="write the report as HTML here (and FILE.json beside it)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a summary")
    p.add_argument("--database", metavar="FILE.db",
                   help="store the report as the rig's commissioning record here (default: the service's store, "
                        "[service] database of the config)")
    p.add_argument("--no-record", action="store_true", help="do not store the report as a commissioning record")
    p.set_defaults(func=run)


def _yes(prompt: str) -> bool:
    """--yes: answer yes, and say so, so that an instruction for the operator (OPEN the e-stop
    chain now) still reaches the operator."""
    print(f"[--yes] {prompt} -> yes", file=sys.stderr, flush=True)
    return True


def _ask(prompt: str) -> bool:
    if not sys.stdin.isatty():
        print(f"{prompt} -> no (not a terminal; use --yes)", file=sys.stderr)
        return False
    return input(f"{prompt} [y/N] ").strip().lower() in ("y", "yes")


def run(args) -> int:
    from rig.model import load_params
    from rig.plc.commission import Commissioning
    from rig.plc.commission_figures import figures_line

    host, port = parse_address(args.plc)
    if args.export_dir is not None and not Path(args.export_dir).is_dir():  # not after 30 s of waiting in stage 5
        what = "no such folder" if not Path(args.export_dir).exists() else "not a folder"
        raise ConfigError(f"--export-dir: {what}: {args.export_dir} (the folder the VIBXPERT exports into)")
    confirm = _yes if args.yes else _ask
    progress = (lambda s: None) if args.json else (lambda s: print(s, file=sys.stderr))
    com = Commissioning(host, port, rack=args.rack, slot=args.slot, export_dir=args.export_dir, confirm=confirm,
                        params=load_params(args.config), log=progress)
    report = com.run()
    if args.report:
        out = Path(args.report)
        out.write_text(report.to_html(), encoding="utf-8")
        out.with_suffix(".json").write_text(report.to_json(), encoding="utf-8")
    if args.json:
        print(report.to_json())
    else:
        for s in report.stages:
            verdict = {True: "PASS", False: "FAIL", None: "----"}[s.passed]
            print(f"{verdict}  {s.title}" + (f": {s.reason}" if s.reason else ""))
            if s.figures:
                print(f"      {figures_line(s.figures)}")
            for note in s.notes:
                print(f"      note: {note}")
        print("commissioning passed" if report.passed else "commissioning FAILED; the outputs are at 0")
    if args.no_record:
        return 0 if report.passed else 1
    try:  # after the report is out: a store that refuses the record loses nothing already shown or written
        record_id, database = _record(report, args)
    except RigError as err:
        print(f"rig commission: the report was NOT stored as the rig's commissioning record: {err}", file=sys.stderr)
        return 3
    print(f"stored as commissioning record {record_id} in {database}", file=sys.stderr)
    return 0 if report.passed else 1


def _record(report, args) -> tuple[int, str]:
    """Store the report (pass or fail) as the rig's commissioning record; later sweeps refer to it."""
    import json

    from rig import __version__
    from rig.settings import load_settings
    from rig.store import Store
    from rig.store.commissioning import record_commissioning

    database = args.database or load_settings(args.config).service.database
    Path(database).parent.mkdir(parents=True, exist_ok=True)  # as rig serve does
    with Store(database) as store:
        return record_commissioning(store, json.loads(report.to_json()), __version__, model_version=0), str(database)
