"""The diagnosis finds effects hidden in sweeps measured on the emulated rig (issue 16).

Each case (tests/diagnose_cases.py) hides one, two or three causes at seeded
random magnitudes, or an effect outside the catalogue, or a bad run, or more
sensor noise, in a sweep measured on the emulated PLC + rig + VIBXPERT over
S7; ``rig diagnose --json`` must name exactly the hidden set (or list it as
ambiguous) with every true value inside its interval, never call an effect
outside the catalogue explained, name the bad run as the outlier, and agree
with a noisy but healthy rig. ``make test`` runs every case on a small grid, the
ones beyond CI_CASES marked ``slow`` (``-m "not slow"`` leaves them out);
``python -m bench diagnose --rates`` runs them over several seeds on the paper's
grid (docs/diagnosis.md §8).
"""

from __future__ import annotations

import json
import os

import pytest

from tests.diagnose_cases import CI_CASES, all_cases, check, describe, make_case_sweep
from tests.integration.test_diagnose import run_cli

SEED = int(os.environ.get("RIG_DIAGNOSE_SEED", "7"))
CASES = [pytest.param(c, id=c.name, marks=() if c.name in CI_CASES else pytest.mark.slow) for c in all_cases()]


@pytest.mark.parametrize("case", CASES)
def test_hidden_effects_are_found(case, tmp_path):
    folder, effects = make_case_sweep(case, tmp_path / "sweep", SEED)
    rc, out, err = run_cli([str(folder), "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert d["verdict"] in ("agrees", "explained", "partly_explained", "unexplained")
    assert d["cause"] == (d["causes"][0]["cause"] if d["causes"] else "none")
    problems = check(case, d, effects)
    assert not problems, f"hidden {effects}: {problems}\n{describe(d)}"
