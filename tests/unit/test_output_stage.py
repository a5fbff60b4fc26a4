"""The SM332 output stage (rig/model/output_stage.py): channels converted in turn, free-running.

Issue 26: a 12-bit SM332 converts its active channels one after another, 0.8 ms each (S7-300 module
data manual: the module's cycle is the sum of its active channels' conversion times). With both
valve channels active each valve is updated every 1.6 ms from whatever OB35 last wrote, channel 1
0.8 ms after channel 0, which adds about 0.8 ms to the chain (half the 1.6 ms hold; the sample age
averages T_s / 2 as for the ideal hold).
"""

from __future__ import annotations

import numpy as np
import pytest

from rig.model import RigParams, RigStepper
from rig.model import output_stage as OS
from rig.model.simulate import run_spec, simulate_batch, simulate_counts

IDEAL = RigParams()
SM332 = IDEAL.with_updates(output_conversion_time=0.0008, output_channels=2)


def _delay(h_ideal, h_stage, f):
    return -np.angle(h_stage.coeffs[0] / h_ideal.coeffs[0]) / (2 * np.pi * f)


@pytest.mark.parametrize("f", [20.0, 50.0])
@pytest.mark.parametrize("mode", ["single", "dual"])
def test_two_channels_at_0_8_ms_add_0_8_ms_of_delay(f, mode):
    """Done means (issue 26): 0.8 ms +- 0.15 ms against the ideal hold at 20 and 50 Hz, single and dual."""
    h0, h1 = simulate_batch([run_spec(IDEAL, f, 100, mode), run_spec(SM332, f, 100, mode)])
    assert _delay(h0, h1, f) == pytest.approx(0.8e-3, abs=0.15e-3)
    # and the longer hold costs amplitude: about 1 % at 50 Hz, less at 20 Hz, never a gain
    ratio = abs(h1.coeffs[0]) / abs(h0.coeffs[0])
    assert 0.98 < ratio < 1.0


def test_one_channel_adds_half_as_much():
    one = IDEAL.with_updates(output_conversion_time=0.0008, output_channels=1)
    h0, h1 = simulate_batch([run_spec(IDEAL, 20.0, 100, "single"), run_spec(one, 20.0, 100, "single")])
    assert _delay(h0, h1, 20.0) == pytest.approx(0.4e-3, abs=0.1e-3)
    assert OS.extra_delay_estimate(one) == pytest.approx(0.4e-3)


def test_each_channel_is_updated_every_1_6_ms_and_channel_1_0_8_ms_after_channel_0():
    n = 16  # two 8 ms patterns
    u = (np.arange(n, dtype=np.int16) + 1) * 100  # sample i is (i + 1) * 100 counts
    f1, f2, held = OS.fine_commands(SM332, u, u, 10)
    for f, first in ((f1, 1), (f2, 9)):  # phase 0.1 ms; channel 1 a conversion time later
        changes = np.flatnonzero(np.diff(f)) + 1
        assert changes[0] == first and set(np.diff(changes)) == {16}  # every 1.6 ms (16 substeps of 0.1 ms)
        # each conversion takes the sample OB35 last wrote: some 1 ms samples are dropped, none repeated
        # within one channel's update, and the pattern repeats every 8 ms (5 updates per 8 samples)
        taken = [int(f[c]) // 100 - 1 for c in changes]
        assert taken == [c // 10 for c in changes]
        assert len(set(taken)) == len(taken) and len(taken) < n
    assert f1[0] == f2[0] == 0  # before its first conversion a channel holds what it held (homing: 0)
    assert held == (int(f1[-1]), int(f2[-1]))


def test_a_third_channel_and_the_ideal_setting():
    assert OS.is_ideal(IDEAL) and OS.extra_delay_estimate(IDEAL) == 0.0
    one = IDEAL.with_updates(output_conversion_time=0.0008, output_channels=1)
    f1, f2, _ = OS.fine_commands(one, np.full(5, 7, np.int16), np.full(5, 9, np.int16), 10)
    assert set(f2) == {0}  # valve 2's channel is not converted: the module holds it at 0


def test_played_in_chunks_the_stepper_sees_what_one_call_sees():
    """The emulated rig advances a few cycles at a time: the stage's phase and held values carry over."""
    rng = np.random.default_rng(1)
    u = rng.integers(-2000, 2000, 97).astype(np.int16)
    whole = simulate_counts(SM332, u, u, substeps=32)
    st = RigStepper(SM332, substeps=32)
    for a in range(0, u.size, 7):
        st.advance(u[a:a + 7], u[a:a + 7])
    x = np.concatenate(st._x)
    assert np.array_equal(x, whole.x)


def test_an_ideal_run_in_a_batch_with_staged_runs_is_unchanged():
    """A staged run in the batch plays every run at one substep per fine sample: the ideal ones must
    come out as in an ideal batch (same steps, same arithmetic; the shared least-squares fit of the
    group leaves rounding differences only)."""
    alone = simulate_batch([run_spec(IDEAL, 35.0, 60, "dual")])[0]
    mixed = simulate_batch([run_spec(IDEAL, 35.0, 60, "dual"), run_spec(SM332, 35.0, 60, "dual")])[0]
    np.testing.assert_allclose(mixed.coeffs, alone.coeffs, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("values,msg", [
    (dict(output_conversion_time=-1e-4), "output_conversion_time"),
    (dict(output_channels=0), "output_channels"),
    (dict(output_conversion_time=0.004, output_channels=4), "module cycle"),
])
def test_bad_stage_parameters_are_refused_by_name(values, msg):
    from rig.errors import ConfigError
    from rig.model import make_params

    with pytest.raises(ConfigError, match=msg):
        make_params(values)


def test_rig_simulate_shows_the_stage_against_the_ideal_hold(capsys):
    import json

    from rig.cli import main

    assert main(["simulate", "--frequency", "50", "--command", "100", "--json",
                 "--set", "output_conversion_time=0.0008", "--set", "output_channels=2"]) == 0
    st = json.loads(capsys.readouterr().out)["output_stage"]
    assert not st["ideal"] and st["module_cycle_ms"] == pytest.approx(1.6)
    for row in st["vs_ideal_hold"].values():
        assert row["extra_delay_ms"] == pytest.approx(0.8, abs=0.15) and row["amplitude_ratio"] < 1
    assert main(["simulate", "--frequency", "50", "--command", "100", "--set", "output_conversion_time=0"]) == 0
    assert "output stage: ideal simultaneous hold" in capsys.readouterr().out
