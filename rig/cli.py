"""The ``rig`` command line. Each subcommand lives in the module that owns its job.

A subcommand module exposes ``register(subparsers)``; it adds its parser and
sets ``func`` to a callable taking the parsed args and returning an exit code.
``RigError`` becomes a one-line message on stderr and exit code 2, never a
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rig import __version__
from rig.errors import RigError

# Modules that register subcommands, in help order.
SUBCOMMAND_MODULES = [
    "rig.model.cli",  # simulate, paper
    "rig.vibxpert.cli",  # import
    "rig.sim.cli",  # emulator
    "rig.api.cli",  # serve
    "rig.plc.commission_cli",  # commission
    "rig.sim.demo",  # demo
    "rig.store.cli",  # export
    "rig.diagnose.cli",  # diagnose
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rig", description="Dual-valve EHES test-rig controller")
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="subcommand", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except RigError as err:
        print(f"rig {args.subcommand}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rig {args.subcommand}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
