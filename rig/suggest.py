"""Typos that point at the typo: "did you mean --frequency?" for ``--frequncy``, "did you mean
frequencies_hz?" for a request's ``frequency_hz``. Python 3.11's argparse suggests nothing, and a
refused name alone leaves the reader to find the right one in --help or the docs.

``close_match`` is the one rule (difflib's ratio); ``RigArgumentParser`` applies it to every
``rig`` parser (rig/cli.py builds the top-level one, and ``add_subparsers`` makes each
subcommand's parser of the same class); rig/api/errors.py applies it to a request body's fields.
"""

from __future__ import annotations

import argparse
import difflib
import re
from collections.abc import Iterable, Sequence

CUTOFF = 0.6  # difflib's default: --frequncy/--frequency 0.95, frequency_hz/frequencies_hz 0.92


def close_match(word: str, candidates: Iterable[str], cutoff: float = CUTOFF) -> str | None:
    """The candidate closest to ``word`` if one is close enough, else None."""
    found = difflib.get_close_matches(word, list(candidates), n=1, cutoff=cutoff)
    return found[0] if found else None


def did_you_mean(word: str, candidates: Iterable[str]) -> str:
    """``"; did you mean X?"`` for the closest candidate, or ``""``."""
    match = close_match(word, candidates)
    return f"; did you mean {match}?" if match is not None and match != word else ""


_INVALID_CHOICE = re.compile(r"invalid choice: '([^']*)' \(choose from (.*)\)$")


class RigArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors name the closest option (or subcommand) to a mistyped one.

    A subcommand's parser refuses the arguments it does not know itself, so that its own options
    are the candidates (argparse would hand them up to the top-level parser, which knows none of
    them). An unknown option is then the error reported: it is the likely cause of any other one
    (``--frequncy 20`` also leaves the required ``--frequency`` missing)."""

    _argv: list[str] = []

    def parse_known_args(self, args: Sequence[str] | None = None, namespace=None):  # type: ignore[override]
        import sys

        self._argv = list(sys.argv[1:] if args is None else args)
        ns, extras = super().parse_known_args(args, namespace)
        if extras and self._is_subcommand():
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns, extras

    def _is_subcommand(self) -> bool:
        return " " in self.prog  # "rig simulate", "rig study envelope"; the top-level one is "rig"

    def error(self, message: str):
        typo = self._unknown_option()
        if typo is not None:
            word, match = typo
            message = f"unrecognized argument {word}; did you mean {match}?"
        else:
            choice = _INVALID_CHOICE.search(message)
            if choice:
                message += did_you_mean(choice.group(1), re.findall(r"'([^']*)'", choice.group(2)))
        super().error(message)

    def _unknown_option(self) -> tuple[str, str] | None:
        """The first ``--name`` of the arguments that is no option of this parser (nor the prefix of
        one, which argparse accepts) but close to one, with that one."""
        known = [o for o in self._option_string_actions if o.startswith("--")]
        commands = {name for a in self._actions if isinstance(a, argparse._SubParsersAction) for name in a.choices}
        for arg in self._argv:
            if arg == "--" or arg in commands:  # what follows a subcommand is its parser's to judge
                break
            if not arg.startswith("--") or len(arg) < 3:
                continue
            word = arg.split("=", 1)[0]
            if word in known or any(o.startswith(word) for o in known):
                continue
            match = close_match(word, known)
            if match is not None:
                return word, match
        return None
