"""The ``rig`` command line. Each subcommand lives in the module that owns its job.

A subcommand module exposes ``register(subparsers)``; it adds its parser and
sets ``func`` to a callable taking the parsed args and returning an exit code.
``RigError`` (and an ``OSError`` on a path or port the user gave) becomes a
one-line message on stderr and exit code 2, never a traceback. Anything else is
a bug: one line says so and where its traceback was saved, exit code 70.
"""

from __future__ import annotations

import argparse
import importlib
import os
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
    "rig.plc.scl.cli",  # plc check
    "rig.sim.demo",  # demo
    "rig.store.cli",  # export
    "rig.diagnose.cli",  # diagnose
    "rig.study.cli",  # study envelope, study sensitivity
]


def build_parser() -> argparse.ArgumentParser:
    from rig.suggest import RigArgumentParser

    # its subcommands' parsers are of its class (add_subparsers): every one names the closest option to a typo
    parser = RigArgumentParser(prog="rig", description="Dual-valve EHES test-rig controller")
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="subcommand", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


# Exit codes: 0 done, 2 the input or the environment is wrong (one line says what), 70 a bug
# in rig itself (EX_SOFTWARE of sysexits.h); 1 is left to subcommands (``import --require-complete``);
# 141 when the reader of stdout went away (``rig paper --json | head``), quietly.
EXIT_USAGE = 2
EXIT_INTERNAL = 70
EXIT_BROKEN_PIPE = 128 + 13  # what a shell reports for a process ended by SIGPIPE


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help/--version (0) or argparse's one-line usage error (2)
        if not _flush_stdout():
            return EXIT_BROKEN_PIPE
        return stop.code if isinstance(stop.code, int) else EXIT_USAGE
    except BrokenPipeError:  # ``rig --help | head -1``
        _drop_stdout()
        return EXIT_BROKEN_PIPE
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    name = f"rig {args.subcommand}"
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a reader that went away (``| head``) shows here, not at exit
        return code
    except BrokenPipeError:  # the reader of stdout closed it: stop quietly, as ``cat`` would
        _drop_stdout()
        return EXIT_BROKEN_PIPE
    except RigError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as err:  # a path the user gave cannot be read or written, a port is taken, ...
        print(f"{name}: error: {_os_error_text(err)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - a bug: say so in one line, keep the traceback for the report
        print(f"{name}: internal error: {type(err).__name__}: {err}", file=sys.stderr)
        print(f"{name}: this is a bug in rig {__version__}, not a problem with your input; please report it "
              f"with the command line and {_save_traceback(err)}", file=sys.stderr)
        return EXIT_INTERNAL


def _flush_stdout() -> bool:
    """Flush stdout; False (and stdout dropped) if its reader went away."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _drop_stdout()
        return False
    return True


def _drop_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's last flush at exit cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout is not a real file (a test's StringIO): nothing to flush
        pass


def _os_error_text(err: OSError) -> str:
    what = err.strerror or str(err) or type(err).__name__
    if isinstance(err, FileNotFoundError) and isinstance(err.filename, (str, bytes, os.PathLike)):
        # "No such file or directory" for a file to be written: it is its folder that is missing
        from pathlib import Path

        path = Path(os.fsdecode(err.filename))
        if not path.parent.exists():
            return f"{path}: no such folder: {path.parent}"
    if err.filename is not None:
        return f"{err.filename}: {what}"
    return what


def _save_traceback(err: BaseException) -> str:
    """Write the traceback to a file (not onto the operator's terminal); return how to find it."""
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(err))
    try:
        fd, path = tempfile.mkstemp(prefix="rig-crash-", suffix=".txt")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError:
        return "the traceback (set RIG_TRACEBACK=1 to print it)"
    if os.environ.get("RIG_TRACEBACK"):
        sys.stderr.write(text)
    return f"the traceback in {path}"


if __name__ == "__main__":
    sys.exit(main())
