"""The outlier step before the veto (rig/diagnose/outliers.vetoing_outliers; issue 27, class 2):
one run that a fit makes worse must not throw away a fit the other runs support, when that run
cannot speak for the chain's accuracy; a fit that makes runs worse in general is still vetoed."""

from __future__ import annotations

import numpy as np

from rig.diagnose.outliers import vetoing_outliers
from rig.diagnose.residuals import MeasuredRun
from rig.model.metrics import Harmonics

FREQS = (8.0, 20.0, 35.0, 50.0)
CMDS = (20.0, 100.0)


def _sweep(noise_50=5e-4, worse=((50.0, 20.0),)):
    runs, base, ext = [], [], []
    for f in FREQS:
        for c in CMDS:
            for m in ("single", "dual"):
                h = np.array([1e-3 * c / 100 * (1.3 if m == "dual" else 1.0) * np.exp(-0.3j), 2e-5, 1e-5])
                noise = np.full(6, noise_50 if (f, c) == (50.0, 20.0) else 5e-4)
                runs.append(MeasuredRun(f, c, m, 8, Harmonics(f, h), noise=noise))
                base.append(Harmonics(f, h * 1.001))  # the baseline: within the accuracy everywhere
                # the fit: as good as the baseline, but 1.2 % off in amplitude where ``worse`` says
                ext.append(Harmonics(f, h * (1.012 if (f, c) in worse else 1.0005)))
    return runs, base, ext


def test_a_run_whose_own_noise_exceeds_the_accuracy_does_not_veto():
    runs, base, ext = _sweep(noise_50=4e-3)  # 2 sigma = 0.8 % > 0.5 %
    rw = np.ones((len(runs), 6))
    got = vetoing_outliers(runs, base, ext, rw)
    # both runs of the point are noisy; at most 10 % of the runs (here one) are set aside
    assert [(runs[i].frequency_hz, runs[i].command_pct) for i in got] == [(50.0, 20.0)]
    assert all("not good to the chain's accuracy" in w and "cannot veto" in w for w in got.values())


def test_a_run_far_off_the_fit_does_not_veto():
    runs, base, ext = _sweep()
    rw = np.ones((len(runs), 6))
    i50 = [i for i, r in enumerate(runs) if r.point == (50.0, 20.0)]
    rw[i50[0]] = 12.0  # misses the fitted model by 12 noise units, the others by 1
    got = vetoing_outliers(runs, base, ext, rw)
    assert list(got) == [i50[0]]
    assert "misses the fitted model by 12" in got[i50[0]]


def test_an_ordinary_run_still_vetoes():
    runs, base, ext = _sweep()
    assert vetoing_outliers(runs, base, ext, np.ones((len(runs), 6))) == {}


def test_a_fit_worse_at_several_points_is_still_vetoed():
    runs, base, ext = _sweep(noise_50=4e-3, worse=((50.0, 20.0), (20.0, 100.0), (35.0, 20.0)))
    assert vetoing_outliers(runs, base, ext, np.ones((len(runs), 6))) == {}


def test_noisy_runs_do_not_carry_the_accuracy_checks_unless_most_are_noisy():
    from rig.diagnose.outliers import noisy_runs

    runs, _, _ = _sweep(noise_50=4e-3)
    got = noisy_runs(runs)
    assert sorted(runs[i].point for i in got) == [(50.0, 20.0), (50.0, 20.0)]
    assert all("not good to the chain's accuracy" in w for w in got.values())
    import dataclasses

    everyone = [dataclasses.replace(r, noise=np.full(6, 4e-3)) for r in runs]
    assert noisy_runs(everyone) == {}  # all noisy: the checks keep them (a third at most is left out)
