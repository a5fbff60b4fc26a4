"""An independent generator of measured sweeps (issue 27: diagnosis outside its own emulator).

It shares no code with rig/: its physics (spec model.md §1-§4, §6 and docs/model.md's wider
catalogue), integrator, measurement chain and export writer are its own, written from the
specs. Only the project's parser reads what it writes. See docs/diagnosis.md, "The independent
generator".
"""

from tests.independent.causes import CAUSES, cause_names, resolve
from tests.independent.sweep import grid, make_sweep, simulate

__all__ = ["CAUSES", "cause_names", "grid", "make_sweep", "resolve", "simulate"]
