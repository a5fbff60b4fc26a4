"""``rig paper --json | head`` ends quietly (issue 24): a real pipe whose reader has gone."""

from __future__ import annotations

import os
import subprocess
import sys

from rig.cli import EXIT_BROKEN_PIPE


def test_a_reader_that_went_away_is_not_an_error():
    read_end, write_end = os.pipe()
    os.close(read_end)  # as ``head`` does once it has its lines: every write now fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "rig.cli", "simulate", "--frequency", "20", "--command", "100",
                               "--valves", "single", "--json"], stdout=write_end, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write_end)
    assert proc.stderr == "", proc.stderr
    assert proc.returncode == EXIT_BROKEN_PIPE
