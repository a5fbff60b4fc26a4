"""``rig plc check FILE.scl``: what STEP 7 V5.x would refuse in an S7-SCL source.

Exit 0: clean (one summary line on stderr); 1: one line per problem on stdout,
``FILE:LINE: message`` (a syntax error ``FILE:LINE:COLUMN: message``); 2: the file cannot be read.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rig.errors import RigError, not_text


def register(sub) -> None:
    p = sub.add_parser("plc", help="the PLC program's S7-SCL source: check it as STEP 7 V5.x would")
    p.set_defaults(func=lambda args: _usage(p))
    plc = p.add_subparsers(dest="plc_command", metavar="COMMAND")
    c = plc.add_parser("check", help="parse and check FILE.scl; one line per problem (FILE:LINE: message)")
    c.add_argument("file", metavar="FILE.scl", help="the S7-SCL source (e.g. rig/plc/s7/ehes_rig.scl)")
    c.set_defaults(func=run_check)


def _usage(parser) -> int:
    parser.print_help(sys.stderr)
    return 2


def run_check(args) -> int:
    from rig.plc.scl import SclSyntaxError, check_text

    path = Path(args.file)
    if path.is_dir():
        raise RigError(f"{path}: is a folder; expected an S7-SCL source file")
    data = path.read_bytes()  # an OSError (missing, unreadable) is the CLI's one line, exit 2
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        try:
            text = data.decode("cp1252")  # STEP 7 V5.x writes sources in the Windows code page
        except UnicodeDecodeError:
            raise RigError(not_text(str(path), err, "an S7-SCL source")) from None
        if "\x00" in text:
            raise RigError(not_text(str(path), err, "an S7-SCL source")) from None
    try:
        problems = check_text(text, str(path))
    except SclSyntaxError as err:
        print(err)
        return 1
    for p in problems:
        print(f"{path}:{p.line}: {p.message}")
    if problems:
        return 1
    print(f"{path}: no problems found (checked as STEP 7 V5.x SCL)", file=sys.stderr)
    return 0
