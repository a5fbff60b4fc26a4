"""Tiny, subnormal and huge numbers in a sweep request and in a model version's parameters.

A command of 5e-324 % passed the sweep request's check and failed later; a parameter of 5e-324
made POST /api/models a 500 (the range message divided by 10**-324, which is 0.0). Both are a 422
now: the request names the field and its smallest value, the parameter is named with its range.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rig.model.params import DEFAULT_CONFIG, RigParams, _short, load_params, range_problem
from rig.protocol.request import MIN_AMPLITUDE_MM, MIN_COMMAND_PCT, SweepRequest
from rig.store import Store
from rig.sweep.model_versions import ModelInvalid, ModelVersions

SUBNORMAL = 5e-324


def _refusal(**fields) -> str:
    with pytest.raises(ValidationError) as err:
        SweepRequest(frequencies_hz=[20.0], **fields)
    return str(err.value)


@pytest.mark.parametrize("value", [SUBNORMAL, 1e-300, 0.0036, MIN_COMMAND_PCT * 0.999])
def test_a_command_below_the_smallest_is_refused_naming_the_field_and_the_bound(value):
    msg = _refusal(commands_pct=[60.0, value])
    assert "commands_pct[1]" in msg and "below the smallest command, 0.01 %" in msg
    assert "1 count = 0.0036 % of 10 V" in msg


@pytest.mark.parametrize("value", [SUBNORMAL, 1e-9, MIN_AMPLITUDE_MM * 0.999])
def test_a_target_amplitude_below_the_smallest_is_refused_naming_the_field_and_the_bound(value):
    msg = _refusal(amplitudes_mm=[value])
    assert "amplitudes_mm[0]" in msg and "below the smallest target, 0.001 mm (1 µm)" in msg


def test_the_smallest_command_and_amplitude_themselves_are_accepted():
    assert SweepRequest(frequencies_hz=[20.0], commands_pct=[MIN_COMMAND_PCT]).commands_pct == [MIN_COMMAND_PCT]
    assert SweepRequest(frequencies_hz=[20.0], amplitudes_mm=[MIN_AMPLITUDE_MM]).amplitudes_mm == [MIN_AMPLITUDE_MM]


@pytest.mark.parametrize("value, shown", [
    (0.005, "0.005"), (300.0, "300"), (1e5, "1e5"), (6e6, "6e6"), (5.65e-3, "0.00565"), (1e-6, "1e-6"),
    (999999.5, "1e6"), (SUBNORMAL, "4.94066e-324"), (-SUBNORMAL, "-4.94066e-324"), (1.7976931348623157e308, "1.79769e308"),
])
def test_a_number_is_shown_short_whatever_its_size(value, shown):
    assert _short(value) == shown


def test_a_subnormal_parameter_is_a_range_refusal_not_a_division_by_zero(tmp_path):
    """What POST /api/models {"parameters": {"g2": 5e-324}} runs; ModelInvalid is its 422."""
    versions = ModelVersions(Store(tmp_path / "rig.db"), load_params(DEFAULT_CONFIG), lambda: None, "test")
    with pytest.raises(ModelInvalid) as err:
        versions.create_manual({"g2": SUBNORMAL}, "", "me")
    assert "valve2_gain_ratio is a ratio (no unit); 4.94066e-324 is outside 0.2–1.5" in str(err.value)
    assert [v["id"] for v in versions.list()["versions"]] == [0]


# every float a JSON body can carry, and the non-finite ones Python can: weighted to the edges
EDGE_FLOATS = st.one_of(
    st.sampled_from([SUBNORMAL, -SUBNORMAL, 2.2250738585072014e-308, 1e-310, 1.7976931348623157e308,
                     -1.7976931348623157e308, 0.0, -0.0, math.inf, -math.inf, math.nan]),
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.floats(min_value=-1e-300, max_value=1e-300, allow_subnormal=True),
    st.integers(min_value=-(10**400), max_value=10**400),
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(n for n, f in RigParams.model_fields.items() if f.annotation is not bool)),
       value=EDGE_FLOATS)
def test_any_number_for_any_parameter_gets_a_sentence_never_an_exception(name, value):
    why = range_problem(name, value)
    assert why is None or (isinstance(why, str) and name in why and len(why) < 300)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(["g2", "supply_pressure", "mass", "bulk_modulus", "dead_volume", "tee_bore",
                             "orifice_transition", "valve_gain", "junction_loss", "pump_flow"]),
       value=st.one_of(st.sampled_from([SUBNORMAL, -SUBNORMAL, 1e-310, 1.7976931348623157e308]),
                       st.floats(max_value=1e-300, min_value=-1e-300), st.floats(min_value=1e300)))
def test_a_tiny_or_huge_parameter_through_post_api_models_is_a_version_or_a_refusal_by_name(
        tmp_path_factory, name, value):
    """Inside the range (5e-324 is a junction loss of 0, nearly) it is a version; outside it, a
    ModelInvalid (the API's 422) naming the parameter; never any other exception (a 500)."""
    from rig.model.params import canonical_name

    versions = ModelVersions(Store(tmp_path_factory.mktemp("v") / "rig.db"), load_params(DEFAULT_CONFIG), lambda: None, "t")
    try:
        made = versions.create_manual({name: value}, "", "me")
    except ModelInvalid as err:
        assert canonical_name(name) in str(err)
    else:
        assert range_problem(canonical_name(name), value) is None and made["id"] >= 1
