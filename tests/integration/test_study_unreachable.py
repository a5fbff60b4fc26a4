"""`rig study --cluster` at an address where no scheduler listens: one clear line, exit 2 (the
check of tests/unit/test_study.py's bad specs; this one opens a socket, so it is not a unit test)."""

from __future__ import annotations

from tests.unit.test_study import UNREACHABLE
from tests.unit.test_study import test_bad_specs_are_one_clear_line_and_exit_2 as check_bad_spec


def test_an_unreachable_cluster_is_one_clear_line_and_exit_2(tmp_path, capsys, monkeypatch):
    args, needle = UNREACHABLE
    check_bad_spec(args, needle, tmp_path, capsys, monkeypatch)
