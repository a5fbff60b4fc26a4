"""The one door from the diagnosis to the model's batch simulation.

Everything the diagnosis simulates goes through ``run_batch``, so that moving
to a batch executor of rig/model (issue 13, a cluster later) is a change here
only.

``substeps_for`` takes rig/model's chooser (``rig.model.numerics.substeps_for``,
which keeps every mode within 0.01 % / 0.01° of 4x the substeps) for every
effect but Coulomb friction. For friction that chooser keeps F_c/((m + m_L) v_f)
h below 0.5, which is 6x more substeps than the diagnosis needs: the
regularisation tanh(v / 1 mm/s) is stiff only while the piston passes
through v = 0, and measured against 64 substeps (docs/diagnosis.md §3)
F_c = 300 N at 10 substeps is within 3e-5, 600 N at 20 within 8e-6, 1 kN at
32 within 3e-5 (relative, harmonic 1), all below 0.01 residual unit (5e-5);
1 kN at 20 substeps (rate x h = 5) is 1.4e-3 off. The rule here keeps the
rate x h at or below 2.5, which holds all of those.
"""

from __future__ import annotations

import math
from typing import Sequence

from rig.model.numerics import substeps_for as _model_substeps
from rig.model.params import RigParams
from rig.model.simulate import RunSpec, simulate_batch

FRICTION_RATE_STEP = 2.5  # largest F_c / ((m + m_L) v_f) * h
FRICTION_VELOCITY = 1e-3  # v_f of the model's tanh(v / v_f), m/s


def substeps_for(p: RigParams) -> int:
    """RK4 substeps per PLC sample for ``p``."""
    if p.coulomb_friction == 0:
        return _model_substeps(p)
    n = _model_substeps(p.with_updates(coulomb_friction=0.0))
    rate = p.coulomb_friction / ((p.mass + getattr(p, "load_mass", 0.0)) * FRICTION_VELOCITY)
    return max(n, math.ceil(rate * p.plc_period / FRICTION_RATE_STEP - 1e-9))


def run_batch(specs: Sequence[RunSpec], substeps: int) -> list:
    """Simulate ``specs`` at ``substeps``; a failed run gives its SimulationError in its place."""
    return simulate_batch(specs, substeps=substeps, raise_errors=False)
