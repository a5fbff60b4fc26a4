"""Compile the model's numba kernels into their on-disk cache once, before many processes need them.

``python -m rig.model.warmup`` runs one short run through each compiled entry point (a single
run: ``integrate``; a batch: ``integrate_batch``; through the ideal hold and through the SM332
stage). numba caches each compiled signature beside the module (``cache=True``), so every
process started afterwards (the rig process, the live simulator, pytest's workers) loads the
machine code instead of compiling it: a fresh clone's first compile takes 10-40 s on a busy
2-core machine, and several processes compiling at once all wait that long.
"""

from __future__ import annotations

import time

from rig.model.params import RigParams
from rig.model.simulate import Mode, run_spec, simulate_batch, simulate_table
from rig.model.table import command_table


def warm(params: RigParams | None = None) -> float:
    """Run each entry point once; return the seconds it took (compile or cache load)."""
    p = RigParams() if params is None else params
    t0 = time.perf_counter()
    staged = p.model_copy(update={"output_conversion_time": 1e-4}) if p.output_conversion_time == 0 else p
    for q in (p, staged):
        simulate_table(q, command_table(50.0, 20.0, q.plc_period), Mode.dual, periods=5)
        simulate_batch([run_spec(q, 50.0, 20.0, m, periods=5) for m in (Mode.single, Mode.dual)])
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"numba kernels ready in {warm():.1f} s")
