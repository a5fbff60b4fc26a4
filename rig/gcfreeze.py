"""Keep the garbage collector's full passes short in the processes that hold a deadline.

CPython's cyclic collector runs its oldest generation in whichever thread triggers it, holding
the interpreter lock for the whole pass, and a pass visits every tracked object. The rig
process's imports alone (numba, scipy, FastAPI's models) leave about 140,000 objects: one full
pass took 92 ms on a quiet machine and three times that on a loaded one, and in a test
process, whose heap grows with every test, passes of 200-380 ms were measured (numbers and
commands in docs/reliability.md). A pass that long stops the PLC heartbeat thread past the
watchdog's 500 ms, and the PLC zeroes the outputs in the middle of a run.

``gc.freeze()`` moves every object alive now into a permanent generation that no pass visits,
so later passes see only what was made after start-up. It is called once, after the imports
and before the PLC is connected, in the rig process and the emulator's process.
"""

from __future__ import annotations

import gc


def freeze_startup_heap() -> int:
    """Collect once, then freeze what is left; returns how many objects no later pass will visit."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
