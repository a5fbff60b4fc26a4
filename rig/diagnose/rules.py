"""The decision rules of the diagnosis, as pure functions (docs/diagnosis.md §5).

Nothing here simulates: each rule takes numbers and returns a decision and
the reason in words, so that the thresholds can be tested directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The chain's accuracy: a model agrees with a run within these.
ACCURACY_AMPLITUDE_PCT = 0.5
ACCURACY_PHASE_DEG = 0.5
ACCURACY_DISTORTION_PCT = 0.5  # harmonics 2-3, % of the fundamental
TOL_AMPLITUDE_FRACTION = 0.005  # one tolerance unit of ln-amplitude (residuals.py)
ACCURACY_PEAK_BIAS_GAIN = 0.01  # absolute; about 0.5 % of a peak bias gain of ~2
# A metric is "made worse beyond accuracy" when the baseline was within the accuracy and
# the extended model is beyond WORSE_FACTOR x accuracy and worse by WORSE_MARGIN x accuracy.
WORSE_FACTOR = 1.25
WORSE_MARGIN = 0.25

MIN_REDUCTION = 0.30  # the causes must cut the validated error by at least 30 % (partly_explained)
MIN_STEP_REDUCTION = 0.20  # each further cause must cut the validated error of the set without it by 20 %
MIN_DELTA_BIC = 6.0  # ... and lower the BIC by at least 6 ("strong" evidence)
NOISE_FLOOR = 2.0  # validated RMS in noise units below which nothing is left to explain
FIT_FLOOR_FACTOR = 2.0  # "explained" also needs the fitted residual within 2x the chain floor


# A further cause whose whole effect a systematic error of the measurement chain would give is
# not named: a gain within 3x the chain's amplitude constant (0.15 %) and a timing offset (a
# phase c + b f) within the phase accuracy at every run, with less than SHAPE tolerance units left.
CHAIN_BIAS_GAIN_PCT = 0.45
CHAIN_BIAS_PHASE_DEG = 0.5
CHAIN_BIAS_SHAPE = 0.5


@dataclass(frozen=True)
class Decision:
    ok: bool
    reason: str


def reduction(before: float, after: float) -> float:
    """Fraction by which ``after`` is below ``before`` (nan if undefined)."""
    if not (math.isfinite(before) and math.isfinite(after)) or before <= 0:
        return math.nan
    return 1.0 - after / before


def accept_first(val_baseline: float, val_with: float, bic_baseline: float, bic_with: float) -> Decision:
    """The first cause: the validated error must fall by MIN_REDUCTION and the BIC must agree."""
    red = reduction(val_baseline, val_with)
    if not math.isfinite(red) or red < MIN_REDUCTION:
        return Decision(False, f"validated error falls by {100 * red:.1f} %, less than {100 * MIN_REDUCTION:.0f} %")
    if not bic_with <= bic_baseline - MIN_DELTA_BIC:
        return Decision(False, f"BIC falls by {bic_baseline - bic_with:.1f}, less than {MIN_DELTA_BIC:g}")
    return Decision(True, f"validated error falls by {100 * red:.1f} % and BIC by {bic_baseline - bic_with:.1f}")


def accept_addition(val_before: float, val_after: float, bic_before: float, bic_after: float) -> Decision:
    """A further cause: something must be left to explain, the held-out error must drop clearly
    (MIN_STEP_REDUCTION) and the information criterion must agree (MIN_DELTA_BIC)."""
    if val_before <= NOISE_FLOOR:
        return Decision(False, f"the set already fits to the noise (validated RMS {val_before:.2f} <= {NOISE_FLOOR:g} noise units)")
    red = reduction(val_before, val_after)
    if not math.isfinite(red) or red < MIN_STEP_REDUCTION:
        return Decision(False, f"validated error falls by {100 * red:.1f} %, less than {100 * MIN_STEP_REDUCTION:.0f} %")
    if not bic_after <= bic_before - MIN_DELTA_BIC:
        return Decision(False, f"BIC falls by {bic_before - bic_after:.1f}, less than {MIN_DELTA_BIC:g}")
    return Decision(True, f"validated error falls by {100 * red:.1f} % and BIC by {bic_before - bic_after:.1f}")


def keep_member(val_without: float, val_with: float, bic_without: float, bic_with: float, first: bool,
                val_baseline: float = math.nan, bic_baseline: float = math.nan) -> Decision:
    """Backward elimination: a member stays only if adding it to the set without it would pass."""
    if first:
        return accept_first(val_baseline, val_with, bic_baseline, bic_with)
    return accept_addition(val_without, val_with, bic_without, bic_with)


def chain_bias_like(effect, frequencies_hz) -> Decision:
    """Is a cause's effect (``effect``: its change of every run's residual, (n, 6) tolerance units:
    ln-amplitude, phase, harmonics 2-3) what a bias of the chain would do? ``ok`` means yes: a
    constant gain within CHAIN_BIAS_GAIN_PCT, a phase c + b f within CHAIN_BIAS_PHASE_DEG on every
    run, and no component left beyond CHAIN_BIAS_SHAPE once those are taken out."""
    import numpy as np

    d = np.asarray(effect, dtype=float)
    f = np.asarray(frequencies_hz, dtype=float)
    if d.ndim != 2 or d.shape[0] == 0 or d.shape[0] != f.size or not np.all(np.isfinite(d)):
        return Decision(False, "no finite effect to compare")
    gain = float(np.mean(d[:, 0]))
    A = np.column_stack([np.ones_like(f), f])
    coef, *_ = np.linalg.lstsq(A, d[:, 1], rcond=None)
    phase = A @ coef
    rest = d.copy()
    rest[:, 0] -= gain
    rest[:, 1] -= phase
    gain_pct = gain * 100 * TOL_AMPLITUDE_FRACTION
    phase_deg = float(np.max(np.abs(phase))) * ACCURACY_PHASE_DEG
    left = float(np.max(np.abs(rest)))
    words = (f"its effect is a gain of {gain_pct:+.2f} % and a timing phase up to {phase_deg:.2f}° "
             f"with {left:.2f} tolerance units left")
    if abs(gain_pct) <= CHAIN_BIAS_GAIN_PCT and phase_deg <= CHAIN_BIAS_PHASE_DEG and left <= CHAIN_BIAS_SHAPE:
        return Decision(True, words + ": a bias of the measurement chain would do the same")
    return Decision(False, words + ": more than a bias of the chain")


def worse_beyond_accuracy(before: float, after: float, accuracy: float) -> bool:
    """|before| within accuracy, |after| beyond it (by the factor and margin above)."""
    b, a = abs(before), abs(after)
    if not (math.isfinite(b) and math.isfinite(a)):
        return False
    return b <= accuracy and a > WORSE_FACTOR * accuracy and a - b > WORSE_MARGIN * accuracy


def verdict(baseline_within: bool, extended_within: bool, n_causes: int, validated_reduction: float,
                 worsened: list[str], fit_to_floor: float) -> str:
    """The verdict from the facts (all over runs that are not outliers):

    * ``agrees``: the baseline is within the chain's accuracy on every run;
    * ``explained``: a set of causes brings every run within the accuracy, its fitted residual is
      within FIT_FLOOR_FACTOR x the chain floor, and it makes no metric worse beyond accuracy;
    * ``partly_explained``: the causes cut the validated error by MIN_REDUCTION or more, but the
      model still misses somewhere (and makes no metric worse beyond accuracy);
    * ``unexplained``: otherwise.
    """
    if baseline_within:
        return "agrees"
    if n_causes == 0 or worsened:
        return "unexplained"
    if extended_within and fit_to_floor <= FIT_FLOOR_FACTOR:
        return "explained"
    if math.isfinite(validated_reduction) and validated_reduction >= MIN_REDUCTION:
        return "partly_explained"
    return "unexplained"
