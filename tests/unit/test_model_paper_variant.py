"""The paper variant (issue 30): its fitted parameters reproduce the paper's simulated Fig. 10
at 20 % and 100 % within 0.05 and Fig. 5's gain_d within 0.06, where the baseline misses."""

import pytest

from rig.model import load_params, simulate_points
from rig.model.paper import (FIT_TARGETS, PAPER_VARIANT, PAPER_VARIANT_SOURCES, _range_entry, paper_report,
                             paper_variant_params)

BASE = load_params()


def _values(p):
    by = {(r.frequency_hz, r.command_pct): r.metrics for r in simulate_points(p, [(20.0, 20.0), (20.0, 100.0)])}
    return [by[(f, c)].peak_bias_gain if q == "peak_bias_gain" else getattr(by[(f, c)], q) for _, q, f, c, _, _ in FIT_TARGETS]


def test_variant_meets_every_target_and_the_baseline_does_not():
    got = _values(paper_variant_params(BASE))
    for (fig, q, f, c, target, tol), v in zip(FIT_TARGETS, got):
        assert abs(v - target) <= tol, (fig, q, f, c, v, target)
    base = _values(BASE)
    assert abs(base[0] - 0.30) > 0.2  # the baseline's Fig. 10 at 20 %: 0.04
    assert abs(base[2] + 0.52) > 0.06  # and its gain_d: -0.66


def test_variant_parameters_have_a_reading_and_a_source():
    assert 0.3 <= PAPER_VARIANT["confluence_coefficient"] < 1.0  # a loss, not a gain
    assert set(PAPER_VARIANT_SOURCES) == set(PAPER_VARIANT)
    assert paper_variant_params(BASE).tee_epsilon < BASE.tee_epsilon  # a wider bore: further from the margin


def test_report_block_has_the_baseline_entries_and_flags_misses():
    pts = [(f, c) for f in (5.0, 20.0, 50.0) for c in (20.0, 100.0)]
    import rig.model.paper as paper

    old = (paper.PAPER_FREQUENCIES, paper.PAPER_COMMANDS)
    paper.PAPER_FREQUENCIES, paper.PAPER_COMMANDS = [5.0, 20.0, 50.0], [20.0, 100.0]
    try:
        vp = paper_variant_params(BASE)
        rep = paper_report(simulate_points(BASE, pts), simulate_points(vp, pts), vp)
    finally:
        paper.PAPER_FREQUENCIES, paper.PAPER_COMMANDS = old
    block = rep["paper_variant"]
    for key in ("fig8_vs_frequency", "fig10_vs_command", "paper_comparison"):
        assert set(block[key] if isinstance(block[key], dict) else block[key][0]) == \
            set(rep[key] if isinstance(rep[key], dict) else rep[key][0])
    assert block["parameters"]["confluence_coefficient"]["value"] == PAPER_VARIANT["confluence_coefficient"]
    misses = {c["figure"] + " " + c["quantity"]: c["miss"] for c in rep["paper_comparison"]}
    vmisses = {c["figure"] + " " + c["quantity"]: c["miss"] for c in block["paper_comparison"]}
    assert misses["Fig. 10 peak bias gain"] and not vmisses["Fig. 10 peak bias gain"]
    assert misses["Fig. 5 gain_d range"] and not vmisses["Fig. 5 gain_d range"]


@pytest.mark.parametrize("ours,inside,miss", [((0.55, 0.65), True, False), ((0.45, 0.65), True, True),
                                               ((0.27, 0.49), False, False), ((0.24, 0.49), False, True)])
def test_miss_rule(ours, inside, miss):
    paper = (0.5, 0.7) if inside else (0.30, 0.46)
    entry = _range_entry("F", "q", paper, ours, "w", 0.0 if inside else 0.05, "within" if inside else "ends")
    assert entry["miss"] is miss and entry["agrees"] is (not miss)
