"""The one door from the diagnosis to the model's batch simulation.

Everything the diagnosis simulates goes through ``run_batch``, which hands the
runs to a batch executor of rig/model (``rig.model.executor``): the
``LocalExecutor`` (the numba batch on the local cores) by default, a
``DaskExecutor`` when the diagnosis is given a cluster (``diagnose(...,
executor=...)``, ``rig diagnose --cluster tcp://HOST:8786`` or
``$RIG_DASK_SCHEDULER``), so that a multi-cause search fans out its candidate
fits over the cluster's workers. Both executors cut the runs into the same
blocks, so a diagnosis on a cluster gives the very numbers of the local one
(tests/integration/test_diagnose_executor.py).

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
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Iterator, Sequence

from rig.errors import SimulationError
from rig.model.executor import Executor, LocalExecutor, make_executor
from rig.model.numerics import substeps_for as _model_substeps
from rig.model.params import RigParams
from rig.model.simulate import RunSpec

FRICTION_RATE_STEP = 2.5  # largest F_c / ((m + m_L) v_f) * h
FRICTION_VELOCITY = 1e-3  # v_f of the model's tanh(v / v_f), m/s

_current: ContextVar[Executor | None] = ContextVar("rig_diagnose_executor", default=None)
_local: list[LocalExecutor] = []  # the process's default executor, made on first use


def substeps_for(p: RigParams) -> int:
    """RK4 substeps per PLC sample for ``p``."""
    if p.coulomb_friction == 0:
        return _model_substeps(p)
    n = _model_substeps(p.with_updates(coulomb_friction=0.0))
    rate = p.coulomb_friction / ((p.mass + getattr(p, "load_mass", 0.0)) * FRICTION_VELOCITY)
    return max(n, math.ceil(rate * p.plc_period / FRICTION_RATE_STEP - 1e-9))


def current_executor() -> Executor:
    """The executor of the diagnosis running in this context; the local one by default."""
    ex = _current.get()
    if ex is not None:
        return ex
    if not _local:
        _local.append(LocalExecutor())
    return _local[0]


@contextmanager
def using(executor: Executor | None = None, cluster: str | None = None) -> Iterator[Executor]:
    """Run the diagnosis' simulations on ``executor``; else on a cluster named by ``cluster``
    (or $RIG_DASK_SCHEDULER), connected here and closed on exit; else on the local cores."""
    own = None
    if executor is None:
        made = make_executor(cluster)
        if isinstance(made, LocalExecutor):
            executor = current_executor()  # keep the process's probed local executor
        else:
            executor = own = made
    token = _current.set(executor)
    try:
        yield executor
    finally:
        _current.reset(token)
        if own is not None:
            own.close()


def run_batch(specs: Sequence[RunSpec], substeps: int) -> list:
    """Simulate ``specs`` at ``substeps``; a failed run gives its SimulationError in its place.

    So does a run that cavitated under the spec's clip (``cavitation_clip``, docs/model.md
    "Cavitation"): the clip forgets the oil that left, so its numbers are set by the clip,
    and a fit must not choose values that only the clip explains. Under the
    default oil-conserving void model a cavitated run is kept, with its ``cavitated_s``."""
    specs = list(specs)
    out = current_executor().run(specs, substeps=substeps, raise_errors=False)
    return [refuse_cavitated(h) if s.params.cavitation_clip else h for s, h in zip(specs, out)]


def refuse_cavitated(h):
    """A cavitated simulated run as the SimulationError that a fit skips; anything else as it is."""
    if getattr(h, "cavitated_s", 0.0) > 0.0:
        return SimulationError(
            f"the run cavitated (a chamber at 0 Pa for {h.cavitated_s * 1e3:.1f} ms, largest void "
            f"{h.max_void_m3 * 1e6:.3g} cm^3): its result is set by the cavitation law, not a fit result"
        )
    return h
