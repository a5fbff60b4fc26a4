"""Keep the garbage collector's full passes short in the processes that hold a deadline.

CPython's cyclic collector runs its oldest generation in whichever thread triggers it, holding
the interpreter lock for the whole pass, and a pass visits every tracked object. The rig
process of `rig demo` holds about 77,000 objects after its imports; `python -m bench gcpause`,
which imports the rig process's modules and more (135,000 objects), measures a full pass at
about 97 ms on a quiet machine. In a test process, whose heap grows with every test, passes of
200-380 ms were logged, 520-730 ms on a loaded machine (docs/reliability.md). A pass that long
stops the PLC heartbeat thread past the watchdog's 500 ms, and the PLC zeroes the outputs in
the middle of a run.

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
