"""Convergence of the RK4 substeps the diagnosis uses for friction (rig/diagnose/executor.py).

``python -m bench.diagnose_numerics``: for F_c = 150 ... 1000 N, 8 runs (8 and 50 Hz, 20 and
100 %, both modes) at the chosen substeps against 4x as many; prints the largest residual
component in tolerance units (0.1 unit is what the diagnosis may lose).
"""
import numpy as np
from rig.model import load_params, run_spec, simulate_batch
from rig.diagnose.executor import substeps_for
from rig.diagnose.residuals import residual
base = load_params()
worst = 0
for fc in (150.0, 300.0, 600.0, 1000.0):
    p = base.with_updates(coulomb_friction=fc)
    specs = [run_spec(p, f, c, m) for f in (8, 50) for c in (20, 100) for m in ("single", "dual")]
    n = substeps_for(p)
    a = simulate_batch(specs, substeps=n)
    b = simulate_batch(specs, substeps=4 * n)
    r = max(float(np.max(np.abs(residual(x, y)))) for x, y in zip(a, b))
    print(f"F_c {fc:6.0f} N: {n} substeps, largest residual component vs {4*n}: {r:.4f} units")
    worst = max(worst, r)
