"""The one door from the diagnosis to the model's batch simulation.

Everything the diagnosis simulates goes through ``run_batch``, so that moving
to the executor of rig/model (issue 13, a cluster later) is a change here only.
``substeps_for`` picks the RK4 substeps per PLC sample for a parameter set so
that every simulated candidate is within 0.1 residual unit of the converged
run (docs/diagnosis.md §3, measured against 64 substeps).
"""

from __future__ import annotations

import math
from typing import Sequence

from rig.model.params import RigParams
from rig.model.simulate import DEFAULT_SUBSTEPS, RunSpec, simulate_batch

MAX_SUBSTEPS = 64


def substeps_for(p: RigParams) -> int:
    """RK4 substeps per PLC sample for ``p``: more where the friction or the spool lag is stiff.

    Friction F_c tanh(v / 1 mm/s) has the stiffness F_c/(m * 1 mm/s): 10
    substeps keep F_c <= 300 N within 3e-5, 20 keep 600 N within 1e-5, 32 keep
    1000 N within 3e-5 (relative, harmonic 1); the rule n >= F_c / 25 N holds
    all three. The spool lag needs h <= tau / 1.2. One unit of residual is
    5e-3, so these errors are below 0.01 unit.
    """
    try:
        from rig.model.simulate import choose_substeps  # rig/model's chooser, when it has one

        return int(min(MAX_SUBSTEPS, max(DEFAULT_SUBSTEPS, choose_substeps(p))))
    except ImportError:
        pass
    n = DEFAULT_SUBSTEPS
    if p.coulomb_friction > 0:
        n = max(n, math.ceil(p.coulomb_friction / 25.0))
    if p.valve_time_constant > 0:
        n = max(n, math.ceil(1.2 * p.plc_period / p.valve_time_constant))
    return int(min(MAX_SUBSTEPS, n))


def run_batch(specs: Sequence[RunSpec], substeps: int) -> list:
    """Simulate ``specs`` at ``substeps``; a failed run gives its SimulationError in its place."""
    return simulate_batch(specs, substeps=substeps, raise_errors=False)
