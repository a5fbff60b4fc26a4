"""Whether a parameter set can be simulated at all, checked before it is stored or used.

A value can be inside every parameter's physical range (rig.model.params.Range) and the set still
be one the fixed-step integrator cannot run: too stiff for ``MAX_SUBSTEPS`` RK4 substeps per PLC
sample (rig.model.numerics), or a state that overflows. ``feasibility_problem`` runs the same
checks a sweep's simulation would meet, cheaply: the substeps, then a short run (0.1 s of the
20 Hz, 100 % command on both valves, from rest). An end stop in that run is not counted against
the parameters: it depends on the grid, which the sweep's own envelope check refuses.
"""

from __future__ import annotations

import numpy as np

from rig.errors import SimulationError
from rig.model.numerics import substeps_for
from rig.model.params import RigParams
from rig.model.table import command_table, expand_table

SHORT_RUN_S = 0.1
SHORT_RUN_HZ = 20.0
SHORT_RUN_PCT = 100.0


def feasibility_problem(p: RigParams) -> str | None:
    """None if ``p`` can be simulated; else why not, in one line (numbers in 3 digits)."""
    from rig.model import kernel as K
    from rig.model.simulate import initial_state, param_vector

    try:
        substeps = substeps_for(p)
    except SimulationError as err:
        return str(err)
    table = command_table(SHORT_RUN_HZ, SHORT_RUN_PCT, p.plc_period)
    n = max(1, round(SHORT_RUN_S / p.plc_period))
    counts = np.ascontiguousarray(expand_table(table.counts, n), dtype=np.int16)
    rec = np.empty((counts.size * substeps + 1, 5))
    try:
        with np.errstate(all="ignore"):
            status, _ = K.integrate(initial_state(p), counts, counts, param_vector(p), False, substeps, rec)
    except (ArithmeticError, ValueError) as err:
        return f"a short run ({SHORT_RUN_S:g} s at {SHORT_RUN_HZ:g} Hz, {SHORT_RUN_PCT:g} %) fails: {type(err).__name__}"
    if status == K.NOT_FINITE:
        return (f"a short run ({SHORT_RUN_S:g} s at {SHORT_RUN_HZ:g} Hz, {SHORT_RUN_PCT:g} % on both valves) diverges "
                "(a state became infinite or NaN)")
    return None
