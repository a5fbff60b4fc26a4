"""The HTML diagnosis report's numbers add up and its chart reads (issue 24): the Gain table's
"all residuals" row, the unit of the validated error, the candidates' log axis."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

from rig.diagnose.report import CANDIDATE_AXIS_TOP, _candidates_figure, _candidates_html, _gain_html


def _metric(b, a):
    return {"before_rms": b, "after_rms": a, "reduction_pct": 100 * (1 - a / b), "before_max": b, "after_max": a}


def _diag():
    # tolerance-scaled residuals and noise-weighted ones differ (as in a real diagnosis); the
    # reduction the diagnosis states is the noise-weighted one: 1 - 0.6/50 = 98.8 %
    base = {"residual_rms": 3.0, "validated_residual_rms": 3.0, "noise_weighted_rms": 50.0}
    ext = {"residual_rms": 0.04, "validated_residual_rms": 0.051, "noise_weighted_rms": 0.5,
           "validated_noise_weighted_rms": 0.6}
    gain = {"error_reduction_pct": 100 * (1 - 0.6 / 50.0), "amplitude_pct": _metric(2.0, 0.1),
            "phase_deg": _metric(1.0, 0.2), "peak_bias_gain": _metric(0.01, 0.002), "per_point": []}
    cands = [{"rank": 1, "cause": "junction_loss", "symbol": "ζ", "unit": "–", "value": 0.35, "validated_error": 0.6,
              "validated_reduction_pct": 98.8, "fit": "ok", "status": "selected"},
             {"rank": 2, "cause": "leakage", "symbol": "C", "unit": "m³/(s·Pa)", "value": 1e-12, "validated_error": 20.0,
              "validated_reduction_pct": 60.0, "fit": "ok", "status": "rejected"},
             {"rank": 3, "cause": "external_load", "symbol": "k_L", "unit": "N/m", "value": 1e9, "validated_error": 3e25,
              "validated_reduction_pct": -1e26, "fit": "ran away", "status": "rejected"}]
    return SimpleNamespace(baseline_error=base, extended_error=ext, gain=gain, candidates=cands)


def test_the_all_residuals_row_adds_up():
    html = _gain_html(_diag())
    row = next(r for r in html.split("<tr>") if "all residuals" in r)
    before, after, reduction = (float(x) for x in re.findall(r"<td>([0-9.]+)(?: %)?</td>", row)[:3])
    assert "noise units" in row
    assert reduction == round(100 * (1 - after / before), 1), (before, after, reduction)


def test_the_validated_error_has_its_unit():
    assert "validated error [noise units]" in _candidates_html(_diag())


def test_a_runaway_candidate_does_not_stretch_the_log_axis():
    d = _diag()
    fig = _candidates_figure(d)
    lo, hi = fig.layout.yaxis.range
    top = CANDIDATE_AXIS_TOP * d.baseline_error["noise_weighted_rms"]
    assert hi <= math.log10(top) + 0.1 and lo <= math.log10(0.6)  # the best candidate is on the chart
    bar = fig.data[0]
    assert max(bar.y) <= top and bar.y[0] == 0.6
    assert "off scale" in bar.text[2] and "3e+25" in bar.text[2]
    assert list(bar.customdata) == [0.6, 20.0, 3e25]  # the hover keeps the true value
