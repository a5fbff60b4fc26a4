"""Target amplitudes (issue 29): the model's inversion, the envelope and the correction law.

The plant in the convergence tests is the model with an effect the planning model does not
know (a weaker valve 2, softer oil, a junction loss, a lower supply): the correction has to
find what the model gets wrong from the "measured" amplitude alone. The emulated rig (its
own chain and INT tables through the PLC) is the plant of tests/integration/test_target_sweep.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.cli import main
from rig.model.params import RigParams
from rig.model.simulate import Mode, run_spec, simulate_batch
from rig.model import target as T

BASE = RigParams()


def h1_mm(p: RigParams, f: float, c: float, mode: str = "dual") -> float:
    return simulate_batch([run_spec(p, f, c, Mode(mode))])[0].amplitude(1) * 1e3


@pytest.mark.parametrize("f,amp,mode", [(5, 2.0, "dual"), (20, 0.5, "dual"), (50, 0.3, "single")])
def test_plan_lands_on_the_model_within_a_hundredth_of_a_percent(f, amp, mode):
    plan = T.plan(BASE, f, amp, mode)
    assert 0 < plan.command_pct <= 100
    # checked with a run of its own, not the plan's own prediction
    assert h1_mm(BASE, f, plan.command_pct, mode) == pytest.approx(amp, rel=1e-4)
    assert plan.slope_mm_per_pct > 0
    assert plan.reachable_mm == pytest.approx(h1_mm(BASE, f, 100, mode), rel=1e-9)
    lo, hi = plan.chamber_pressure_mpa
    assert 0 < lo < hi < BASE.supply_pressure / 1e6


def test_more_than_full_command_is_unreachable_naming_the_command_limit():
    with pytest.raises(T.Unreachable) as exc:
        T.plan(BASE, 50, 0.7, "dual")
    assert exc.value.limit == "command"
    assert "100 %" in str(exc.value) and "0.6009" in str(exc.value)


def test_beyond_the_stroke_is_unreachable_naming_the_stroke():
    with pytest.raises(T.Unreachable) as exc:
        T.plan(BASE, 5, 45.0, "dual")
    assert exc.value.limit == "stroke"


def test_a_pump_too_small_is_named():
    weak = BASE.with_updates(pump_flow=1e-4)  # 6 L/min: the amplitude saturates near 2.1 mm at 5 Hz
    with pytest.raises(T.Unreachable) as exc:
        T.plan(weak, 5, 2.5, "dual")
    assert exc.value.limit == "supply_flow" and "pump" in str(exc.value)


def test_ideal_and_nonsense_targets_are_refused():
    with pytest.raises(ValueError):
        T.plan(BASE, 20, 0.5, "ideal")
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            T.plan(BASE, 20, bad, "dual")


PLANTS = {
    "valve 2 at 80 %": BASE.with_updates(valve2_gain_ratio=0.8),
    "oil at half its bulk modulus": BASE.with_updates(bulk_modulus=3.5e8),
    "junction loss 0.5": BASE.with_updates(junction_loss=0.5),
    "supply 12 % low": BASE.with_updates(supply_pressure=5.3e6),
}


@pytest.mark.parametrize("plant", list(PLANTS), ids=list(PLANTS))
@pytest.mark.parametrize("f,amp", [(5, 2.0), (50, 0.4)])
def test_a_hidden_effect_is_corrected_in_at_most_three_runs(plant, f, amp):
    rig = PLANTS[plant]
    plan = T.plan(BASE, f, amp, "dual")
    command, previous = plan.command_pct, None
    first_error = None
    runs = 0
    for _ in range(3):
        runs += 1
        measured = h1_mm(rig, f, command)
        error = abs(measured - amp) / amp
        first_error = error if first_error is None else first_error
        if error <= 0.01:
            break
        predicted = h1_mm(BASE, f, command)
        slope = T.plan(BASE, f, predicted, "dual").slope_mm_per_pct
        command, previous = T.correct(command, measured, amp, slope, predicted, previous), (command, measured)
    assert error <= 0.01, f"{plant}: {error:.2%} after {runs} runs"
    assert runs <= 2  # the model's Jacobian lands the second run for each of these
    assert first_error > 0.01 or plant == "oil at half its bulk modulus"  # the effect was there to correct


def test_the_correction_is_bounded():
    # a reading 10x too small must not throw the valves to full scale at once
    assert T.correct(30.0, 0.05, 0.5, 0.017, 0.5) == pytest.approx(60.0)
    assert T.correct(30.0, 5.0, 0.5, 0.017, 0.5) == pytest.approx(15.0)
    assert T.correct(80.0, 0.1, 0.5, 0.017, 0.5) == pytest.approx(100.0)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError):
            T.correct(30.0, bad, 0.5, 0.017, 0.5)


def test_full_command_amplitudes_are_the_100_pct_runs():
    a = T.full_command_amplitudes([BASE, BASE.with_updates(supply_pressure=5e6)], [20.0, 50.0])
    assert a.shape == (2, 2, 2)
    assert a[0, 0, 1] == pytest.approx(h1_mm(BASE, 20, 100, "dual"), rel=1e-12)
    assert a[0, 1, 0] == pytest.approx(h1_mm(BASE, 50, 100, "single"), rel=1e-12)
    assert np.all(a[1] < a[0])  # less supply, less reach


def test_simulate_amplitude_mm_prints_the_command(capsys):
    assert main(["simulate", "--frequency", "20", "--amplitude-mm", "0.5", "--json"]) == 0
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["target"]["amplitude_mm"] == 0.5
    assert out["runs"]["dual"]["h1_amp_mm"] == pytest.approx(0.5, rel=1e-4)
    assert out["command_pct"] == pytest.approx(out["target"]["command_pct"])


@pytest.mark.parametrize("argv,needle", [
    (["--amplitude-mm", "0.7", "--frequency", "50"], "unreachable (command)"),
    (["--amplitude-mm", "0.5", "--frequency", "20", "--command", "50"], "give one of them"),
    (["--frequency", "20"], "--command PCT or --amplitude-mm"),
    (["--amplitude-mm", "0.5", "--frequency", "20", "--valves", "ideal"], "single or dual"),
])
def test_simulate_amplitude_mm_errors_are_one_line(argv, needle, capsys):
    assert main(["simulate", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_a_long_command_run_that_drifts_into_the_end_stop_is_found():
    # 200 periods at 5 Hz, 100 %: the asymmetric cylinder's mean creeps to the end cap (8 periods do not)
    hits = T.end_stop_runs(BASE, [(5.0, 50.0), (5.0, 100.0), (50.0, 100.0)], periods=200)
    assert {(f, c) for f, c, _, _ in hits} == {(5.0, 100.0)}
    assert all("end stop" in why for *_, why in hits)
    assert T.end_stop_runs(BASE, [(5.0, 100.0), (50.0, 100.0)], periods=8) == []
