"""The chain-bias nuisance of the search (rig/diagnose/chain_bias.py, docs/diagnosis.md §4).

The nuisance's columns are checked against the residual of records that a biased chain would
give (Harmonics.scaled / .delayed of rig.model, residuals.residual), not against themselves; the
bounded re-fit must take a bias within the chain's limits entirely and one beyond them only up to
the limit. The search-level behaviour (a flat-gain cause is not named as an extra cause for a
chain bias) is tested on emulated sweeps in tests/integration/test_diagnose_hidden.py (the bias_pair cases).
"""

import numpy as np

from rig.diagnose import chain_bias
from rig.diagnose.causes import catalogue
from rig.diagnose.evaluate import Eval
from rig.diagnose.joint import JointFit
from rig.diagnose.residuals import residual
from rig.model import load_params
from rig.model.metrics import Harmonics

FREQS = np.repeat([8.0, 20.0, 35.0, 50.0], 4)  # 4 runs per frequency (2 commands x 2 modes)


def _harmonics(rng, f):
    return Harmonics(f, np.array([1e-3 * np.exp(1j * rng.uniform(-3, 3)), 2e-5 + 1e-5j, -1e-5 + 3e-6j]))


def test_the_columns_are_what_a_biased_chain_does_to_the_residual():
    rng = np.random.default_rng(1)
    gain, delay = 1.0038, 17e-6
    W = rng.uniform(2.0, 9.0, size=(FREQS.size, 6))
    R = []
    for f in FREQS:
        model = _harmonics(rng, f)
        measured = model.scaled(gain).delayed(delay)  # the same motion, read by a biased chain
        R.append(residual(measured, model))
    Rw = np.array(R) * W
    N = chain_bias.columns(W, FREQS)
    corrected = Rw.ravel() + N @ np.array([gain - 1.0, delay])
    assert np.max(np.abs(Rw)) > 5.0  # the bias is far beyond the noise in these units
    assert np.max(np.abs(corrected)) < 0.02  # and the nuisance at the true bias takes it out (to 1st order)
    assert np.all(Rw[:, 2:] == 0.0) or np.max(np.abs(Rw[:, 2:])) < 1e-9  # harmonics 2-3 (D_k) untouched


def _fit_with(Rw: np.ndarray, J: np.ndarray) -> JointFit:
    cause = next(c for c in catalogue(load_params()) if c.name == "valve_mismatch")
    n = Rw.shape[0]
    ev = Eval({}, list(range(n)), Rw / 4.0, Rw, [], True)
    fit = JointFit((cause,), np.array([cause.primary.to_z(1.0)]), ev, J)
    fit.heldout_Rw = Rw.copy()  # held-out runs simulated at the optimum of each fold
    fit.fold_z = {f: fit.z.copy() for f in range(4)}
    return fit


def test_refit_takes_a_bias_within_the_limits_and_clips_one_beyond():
    rng = np.random.default_rng(2)
    W = np.full((FREQS.size, 6), 4.0)
    fold_of = np.repeat(np.arange(4), 4)
    dual = np.tile([0.0, 1.0, 0.0, 1.0], 4)
    J = np.zeros((FREQS.size, 6))
    J[:, 0] = 30.0 * dual  # a dual-only amplitude change per unit z, like valve_mismatch
    N = chain_bias.columns(W, FREQS)
    noise = 0.05 * rng.standard_normal(FREQS.size * 6)

    within = (-(N @ np.array([-0.004, 15e-6])) + noise).reshape(-1, 6)  # a chain 0.4 % low, 15 us late
    b = chain_bias.refit(_fit_with(within, J.reshape(-1, 1)), W, fold_of, FREQS)
    assert abs(b.gain - (-0.004)) < 2e-4 and abs(b.delay_s - 15e-6) < 1e-6
    assert b.validated_w() < 0.2 and b.k == 3
    assert np.sum(within**2) > 100 * b.ss

    beyond = (-(N @ np.array([0.012, 0.0])) + noise).reshape(-1, 6)  # 1.2 %: more than a chain bias
    b = chain_bias.refit(_fit_with(beyond, J.reshape(-1, 1)), W, fold_of, FREQS)
    assert abs(b.gain - chain_bias.GAIN_MAX) < 1e-9
    # what is beyond the chain's limit (0.75 % = 6 noise units here) is left for a cause to explain
    # in the single runs (the dual-only cause takes it in the dual runs)
    assert np.all(np.abs(b.heldout_Rw[dual == 0, 0] - 6.0) < 0.5)
