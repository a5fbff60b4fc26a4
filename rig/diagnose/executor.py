"""The one door from the diagnosis to the model's batch simulation.

Everything the diagnosis simulates goes through ``run_batch``, so that moving
to a batch executor of rig/model (issue 13, a cluster later) is a change here
only. The RK4 substeps of a parameter set come from rig/model's chooser
(``rig.model.numerics.substeps_for``): every simulated candidate is then
within 0.01 % / 0.01° of a run with 4x the substeps, far inside the 0.1
residual unit (0.05 %, 0.05°) the diagnosis needs.
"""

from __future__ import annotations

from typing import Sequence

from rig.model.numerics import substeps_for as _model_substeps
from rig.model.params import RigParams
from rig.model.simulate import RunSpec, simulate_batch


def substeps_for(p: RigParams) -> int:
    """RK4 substeps per PLC sample for ``p`` (rig/model's chooser)."""
    return _model_substeps(p)


def run_batch(specs: Sequence[RunSpec], substeps: int) -> list:
    """Simulate ``specs`` at ``substeps``; a failed run gives its SimulationError in its place."""
    return simulate_batch(specs, substeps=substeps, raise_errors=False)
