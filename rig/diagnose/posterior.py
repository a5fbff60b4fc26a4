"""Approximate posterior probabilities of the cause sets the search visits.

Look-alike causes (a sensor reading 5 % low, a supply pressure 10 % low) are
not a yes/no question: the honest answer names both, each with its odds. For
every set of causes the search fitted (the baseline, the empty set, included)
the evidence is approximated by the BIC, and with the prior stated below the
sets get probabilities:

    P(S | data) = exp(-BIC_S / 2) / sum over visited sets T of exp(-BIC_T / 2)

- ``BIC_S = n ln(max(SS_S, n) / n) + k_S ln n`` (unknown variance, the sum of
  squares floored at n: a set that fits to the noise cannot be preferred for
  fitting the noise), n = 6 components x runs, k_S the set's parameters.
- ``SS_S`` weights each residual component with the measured noise of its run
  *and* the chain's systematic floor (0.15 % amplitude, 0.05 degrees,
  residuals.CHAIN) in quadrature: two sets that differ by less than the chain
  can be wrong by are not told apart by odds the chain cannot back.
- The prior is uniform over the visited sets: each set as likely as any other
  before the data (the BIC's k ln n already charges every parameter). Sets the
  search never fitted are not in the sum; so the probabilities are relative to
  what was visited (search.py fits every cause screening does not rule out).

``AMBIGUOUS_FACTOR``: every visited set, not nested in the chosen one (a
subset or superset is the question whether a cause is needed, which the rules
answer), whose probability is within this factor of the chosen set's, is
reported as ambiguous with its probability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from rig.diagnose.residuals import CHAIN

AMBIGUOUS_FACTOR = 20.0  # sets within 1/20 of the chosen set's probability are named beside it
PRIOR = "uniform over the cause sets the search fitted (the baseline included)"
EVIDENCE = ("BIC of the residual weighted by each run's measured noise and the chain's systematic floor "
            "(0.15 %, 0.05°) in quadrature; unknown variance, floored at the noise")


@dataclass
class SetProbability:
    names: tuple[str, ...]
    probability: float
    bic: float
    fit: Any  # the JointFit


def _names(fit) -> tuple[str, ...]:
    return tuple(sorted(c.name for c in fit.causes))


def posterior(fits: Sequence, sigma_tol: np.ndarray) -> list[SetProbability]:
    """The visited sets with their probabilities, best first.

    ``fits``: JointFits on the same runs (``fit.ev.R`` (n, 6) in tolerance units);
    ``sigma_tol`` (n, 6): each run's measured noise in tolerance units."""
    var = np.asarray(sigma_tol, dtype=float) ** 2 + CHAIN[None, :] ** 2
    rows = []
    seen: set = set()
    for f in fits:
        ev = getattr(f, "ev", None)
        if ev is None or not ev.valid or np.shape(ev.R) != var.shape:
            continue
        key = _names(f)
        if key in seen:
            continue
        seen.add(key)
        n = ev.R.size
        ss = float(np.sum(ev.R**2 / var))
        b = n * math.log(max(ss, n) / n) + f.k * math.log(n)
        rows.append((key, b, f))
    if not rows:
        return []
    b0 = min(b for _, b, _ in rows)
    w = np.array([math.exp(-(b - b0) / 2) for _, b, _ in rows])
    w /= w.sum()
    out = [SetProbability(k, float(p), b, f) for (k, b, f), p in zip(rows, w)]
    return sorted(out, key=lambda s: -s.probability)


def probability_of(post: Sequence[SetProbability], names: Sequence[str]) -> float:
    key = tuple(sorted(names))
    return next((s.probability for s in post if s.names == key), 0.0)


def marginal(post: Sequence[SetProbability], cause: str) -> float:
    """The probability that ``cause`` is among the causes (summed over the visited sets holding it)."""
    return float(sum(s.probability for s in post if cause in s.names))


def rivals(post: Sequence[SetProbability], chosen: Sequence[str], factor: float = AMBIGUOUS_FACTOR) -> list[SetProbability]:
    """Sets not nested in ``chosen`` whose probability is within ``factor`` of the chosen set's."""
    c = set(chosen)
    p0 = probability_of(post, chosen)
    out = []
    for s in post:
        n = set(s.names)
        if not n or n == c or n <= c or n >= c:
            continue
        if s.probability * factor >= p0 and s.probability > 0:
            out.append(s)
    return out


def odds_words(post: Sequence[SetProbability], top: int = 4) -> str:
    """'junction_loss 0.71, leakage 0.27, ...' for the report."""
    return ", ".join(f"{'+'.join(s.names) or 'baseline'} {s.probability:.2g}" for s in post[:top])
