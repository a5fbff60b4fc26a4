"""A first ``rig diagnose`` showed nothing for 30 s (issue 24): on a terminal a line tells the
seconds and model runs so far; a pipe or a file never gets it."""

from __future__ import annotations

import io
import time

from rig.diagnose import evaluate
from rig.diagnose.cli import TerminalProgress


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_on_a_terminal_the_line_counts_seconds_and_model_runs_then_is_cleared():
    out = Tty()
    with TerminalProgress(out, "diagnosing 60 runs", period_s=0.01) as p:
        deadline = time.monotonic() + 5
        while p.lines < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        evaluate.MODEL_RUNS_DONE[0] += 240  # as the evaluators count them
        n = p.lines
        while p.lines < n + 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    text = out.getvalue()
    assert "diagnosing 60 runs: " in text and "preparing the model" in text
    assert "240 model runs" in text
    assert text.endswith("\r\033[K")  # the terminal line is left clean for the verdict


def test_not_on_a_terminal_nothing_is_written():
    out = io.StringIO()
    with TerminalProgress(out, "diagnosing", period_s=0.01):
        time.sleep(0.05)
    assert out.getvalue() == ""
