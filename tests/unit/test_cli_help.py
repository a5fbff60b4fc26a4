"""``--help`` works on every subcommand, at every depth (issue 24: a bare ``%`` in a help string
made ``rig study envelope --help`` a ``TypeError``), and a reader that goes away is not an error."""

from __future__ import annotations

import argparse
import contextlib
import io

import pytest

from rig.cli import EXIT_BROKEN_PIPE, build_parser, main


def _command_paths(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    paths = [prefix]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                paths += _command_paths(child, (*prefix, name))
    return paths


PATHS = _command_paths(build_parser())


def test_the_walk_finds_the_nested_commands():
    assert ("study", "envelope") in PATHS and ("study", "sensitivity") in PATHS and ("demo",) in PATHS
    assert len(PATHS) >= 12


@pytest.mark.parametrize("path", PATHS, ids=lambda p: " ".join(p) or "rig")
def test_help_of_every_command_prints_and_exits_0(path):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([*path, "--help"])
    assert code == 0, err.getvalue()
    assert out.getvalue().startswith("usage: rig"), out.getvalue()[:200]
    assert err.getvalue() == ""


class _ClosedPipe(io.StringIO):
    def write(self, s):  # noqa: ARG002 - the reader has gone
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(32, "Broken pipe")


@pytest.mark.parametrize("argv", [["--help"], ["study", "envelope", "--help"],
                                  ["simulate", "--frequency", "20", "--command", "100", "--valves", "single", "--json"]])
def test_a_closed_stdout_ends_quietly(argv, monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stdout", _ClosedPipe())
    with contextlib.redirect_stderr(err):
        code = main(argv)
    assert code == EXIT_BROKEN_PIPE
    assert err.getvalue() == ""
