"""The SM332 analog output stage: what the valves get from the samples OB35 writes.

OB35 writes one INT per channel every ``plc_period`` (T_s). An ideal module
would hold both channels from that instant for one T_s (the spec's
zero-order hold; ``output_conversion_time = 0``, the default). The 12-bit
SM332 modules instead convert their active channels one after another,
``output_conversion_time`` (t_c) each, free-running against OB35: the module's
cycle is T_m = ``output_channels`` * t_c, and channel k is converted at

    t = phi + k t_c + j T_m,   j = 0, 1, 2, ...

each time taking whatever OB35 wrote last (sample floor(t / T_s)), and holding
it until its next conversion. With t_c = 0.8 ms and two channels that is a
1.6 ms update per valve, with the 1 ms samples dropped and repeated in an
8 ms pattern, and about 0.8 ms of extra delay on average (docs/plc-interface.md).

The module's phase phi against OB35 is not known on a real rig (it drifts, the
two clocks are independent). The model takes phi = g / 2, where g is the
spacing of the conversion instants modulo T_s (g = gcd(T_m, T_s)): the phase
whose mean sample age is T_s / 2, the average over all phases.

The stage is a transform of the command input, before the kernel: it turns the
per-sample counts into counts held for one integrator substep each (h = T_s /
substeps), so ``rig.model.kernel.integrate`` runs unchanged with a period of h
and one substep per sample, on the same time grid and with the same recorded
rows as the ideal hold. A conversion instant is snapped to the nearest substep
(at most h / 2: 0.05 ms at the default 10 substeps) and takes the sample held
in that substep.
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import lru_cache

import numpy as np

from rig.model.params import RigParams


def is_ideal(p: RigParams) -> bool:
    """True for the ideal simultaneous hold at plc_period (the spec's model)."""
    return p.output_conversion_time == 0.0


def module_cycle(p: RigParams) -> float:
    """T_m: the time the module takes to convert all its active channels once [s]."""
    return p.output_channels * p.output_conversion_time


def module_phase(p: RigParams) -> float:
    """phi: half the spacing of the conversion instants modulo T_s (see the module docstring)."""
    return _phase(module_cycle(p), p.plc_period)


@lru_cache(maxsize=64)
def _phase(module_cycle_s: float, plc_period_s: float) -> float:
    tm = Fraction(module_cycle_s).limit_denominator(10**7)
    ts = Fraction(plc_period_s).limit_denominator(10**7)
    if tm == 0:
        return 0.0
    den = tm.denominator * ts.denominator // math.gcd(tm.denominator, ts.denominator)
    g = Fraction(math.gcd(int(tm * den), int(ts * den)), den)
    return float(g / 2)


def extra_delay_estimate(p: RigParams) -> float:
    """The stage's mean delay beyond the ideal hold, T_m / 2 (hold) + T_s/2 - T_s/2 (sample age) [s].

    With the phase of ``module_phase`` the mean age of the sample a conversion takes is T_s / 2,
    as for the ideal hold, so what is left is half the module's cycle."""
    return 0.5 * module_cycle(p) if not is_ideal(p) else 0.0


def fine_commands(p: RigParams, u1: np.ndarray, u2: np.ndarray, substeps: int, *,
                  start_sample: int = 0, held: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(f1, f2, held_after): the counts each valve sees in each substep of the samples given.

    ``u1``, ``u2``: what OB35 wrote in samples start_sample .. start_sample + n - 1 (the time
    origin, t = 0, is sample 0: the module's phase is taken against it). ``held``: what the two
    channels held before the first conversion inside these samples (0 at the start of a run:
    homing left the outputs at 0). Returns arrays of n * substeps counts and what the channels
    hold after them, for the next call."""
    u = (np.asarray(u1, dtype=np.int16), np.asarray(u2, dtype=np.int16))
    n = u[0].size
    if u[1].size != n:
        raise ValueError("valve command arrays differ in shape")
    tc, tm = p.output_conversion_time, module_cycle(p)
    h = p.plc_period / substeps
    m0 = start_sample * substeps  # the first substep of these samples, counted from t = 0
    big_n = n * substeps
    phi = module_phase(p)
    out = []
    after = []
    for k in range(2):
        # channel 0 is valve 1's, channel 1 valve 2's; a channel beyond the active ones is held at 0
        if k >= p.output_channels:
            out.append(np.zeros(big_n, dtype=np.int16))
            after.append(0)
            continue
        # the conversion instants, snapped to the substep grid, that fall inside these samples; each
        # takes the sample OB35 last wrote (the one held in that substep) and holds it
        off = phi + k * tc
        j = max(0, math.floor((m0 * h - off) / tm) - 1)
        steps: list[int] = []
        while True:
            st = round((off + j * tm) / h) - m0
            if st >= big_n:
                break
            if st >= 0 and (not steps or st > steps[-1]):
                steps.append(st)
            j += 1
        uk = u[k]
        values = [int(held[k])] + [int(uk[st // substeps]) for st in steps]
        bounds = [0, *steps, big_n]
        lengths = [b - a for a, b in zip(bounds, bounds[1:])]
        out.append(np.repeat(np.array(values, dtype=np.int16), lengths))
        after.append(values[-1])
    return out[0], out[1], (after[0], after[1])
