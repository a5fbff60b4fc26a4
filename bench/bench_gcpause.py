"""The collector's full pass in the rig process, before and after rig.gcfreeze.

A full pass holds the interpreter lock for its whole length, so it is the longest the PLC
heartbeat thread can be kept waiting by it (the watchdog trips at 500 ms). The heap stands in for
the rig process's: its modules and the diagnosis package imported, the model kernels loaded (about
135,000 objects; the rig process of `rig demo` freezes about 77,000). Median of 5 passes each,
side by side in this process.
"""

from __future__ import annotations

import gc
import importlib

from bench.common import median_time

RIG_PROCESS_MODULES = ("rig.sweep.rig_process", "rig.sweep.core", "rig.sweep.runner", "rig.sweep.simulator",
                       "rig.sweep.plc_driver", "rig.model.simulate", "rig.model.target", "rig.vibxpert",
                       "rig.store", "rig.diagnose")


def run() -> None:
    for name in RIG_PROCESS_MODULES:
        importlib.import_module(name)
    from rig.model.params import RigParams
    from rig.model.simulate import Mode, run_spec, simulate_batch

    simulate_batch([run_spec(RigParams(), 20.0, 60.0, Mode.dual, periods=6)])  # the kernels loaded
    objects = len(gc.get_objects())
    before, _ = median_time(gc.collect)
    from rig.gcfreeze import freeze_startup_heap

    frozen = freeze_startup_heap()
    after, _ = median_time(gc.collect)
    gc.unfreeze()
    print(f"rig process heap: {objects} tracked objects, {frozen} frozen")
    print(f"full collector pass: {before * 1e3:.1f} ms without the freeze, {after * 1e6:.0f} µs after it "
          f"(ratio {after / before:.5f}; the watchdog allows 500 ms of heartbeat silence)")
