"""What the service answers, as typed records: the routes' ``response_model`` and the builders
that make them from what the store holds.

The sweep resource is lean: state, progress and each point's summary metrics (a few KB for
50 points). A point's curves (displacement over one period, bias gain, gain_s, gain_d) are a
resource of their own, ``/api/sweeps/{id}/points/{index}``, fetched when a point is shown.
Progress comes from the store alone (no runner state), so it is right for a finished sweep,
for a sweep of another process, and after a restart.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import datetime, timedelta
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from rig.protocol.runs import Valves
from rig.protocol.states import LIVE_SWEEP_STATES, PointState, SweepState
from rig.sweep.eta import eta_s, nominal_point_s

METRIC_KEYS = ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain")
CURVE_KEYS = ("t_s", "x_single_mm", "x_dual_mm", "bias_gain", "gain_s", "gain_d")
# What the sweep resource shows of a diagnosis; the whole of it is /api/sweeps/{id}/diagnosis.
DIAGNOSIS_SUMMARY_KEYS = ("id", "verdict", "cause", "causes", "ambiguous", "outliers", "next_experiment", "unexplained",
                          "parameters", "interval", "parameter_info", "gain", "decision", "summary")


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MetricSummary(_Record):
    """A point's figures (measured or simulated); null where a figure is undefined."""

    amp_single_mm: float | None
    amp_dual_mm: float | None
    improvement: float | None
    peak_bias_gain: float | None


class MetricCurves(MetricSummary):
    """The figures and the curves over one period (``t_s`` is the time within the period)."""

    t_s: list[float | None] | None = None
    x_single_mm: list[float | None] | None = None
    x_dual_mm: list[float | None] | None = None
    bias_gain: list[float | None] | None = None
    gain_s: list[float | None] | None = None
    gain_d: list[float | None] | None = None


class RunInfo(_Record):
    valves: Valves
    file_name: str
    n_samples: int
    sample_rate_hz: float


class PointTarget(_Record):
    """A target-amplitude sweep's point (rig.sweep.targets): what it aimed at and what it reached."""

    target_index: int = Field(description="which target of the request (frequency-major)")
    amplitude_mm: float = Field(description="the target harmonic-1 displacement amplitude [mm]")
    valves: Valves = Field(description="the run whose amplitude is the target")
    command_pct: float = Field(description="the command this point played [%]")
    attempt: int = Field(description="this point's run of its target: 1 = the model's command, 2… = corrected")
    iterations: int = Field(description="the target's measured runs up to and including this point")
    max_runs: int
    tolerance_pct: float
    achieved_mm: float | None = Field(description="measured harmonic-1 amplitude of the target run [mm]")
    error_pct: float | None = Field(description="(achieved − target) / target [%]")
    outcome: str = Field(description="pending, reached, corrected (a next point follows), missed (the last run "
                                     "was still off: the point failed), failed (a run failed)")
    predicted_mm: float | None = Field(None, description="the model's amplitude at the first command")
    note: str | None = None


class PointSummary(_Record):
    index: int
    frequency_hz: float
    command_pct: float
    state: PointState
    reason: str | None
    runs: list[Valves] = Field(description="the runs stored; their details are in the point resource")
    measured: MetricSummary | None
    simulated: MetricSummary | None
    target: PointTarget | None = Field(None, description="a target-amplitude sweep's point: its target and outcome")


class PointDetail(_Record):
    sweep_id: int
    index: int
    frequency_hz: float
    command_pct: float
    state: PointState
    reason: str | None
    updated_at: str
    runs: list[RunInfo]
    measured: MetricCurves | None
    simulated: MetricCurves | None


class CurrentPoint(_Record):
    index: int
    frequency_hz: float
    command_pct: float
    run: Valves | None = Field(description="the run being measured, when known")


class Progress(_Record):
    done: int
    failed: int
    total: int
    current: CurrentPoint | None = None
    eta_s: float | None = Field(None, description="seconds left, as estimated at eta_at (from the finished points' pace)")
    eta_at: str | None = Field(None, description="when eta_s was estimated (the end of the last finished point)")
    expected_end_at: str | None = Field(None, description="eta_at + eta_s: when the sweep should end")


class Counts(_Record):
    done: int
    failed: int
    total: int


class SweepView(_Record):
    id: int
    label: str
    state: SweepState
    reason: str | None
    created_at: str
    started_at: str | None
    finished_at: str | None
    software_version: str
    plc_identity: dict
    request: dict
    progress: Progress
    points: list[PointSummary]
    diagnosis: dict | None = Field(description="the latest diagnosis in short; all of it at /api/sweeps/{id}/diagnosis")
    model_id: int | None = Field(None, description="the model version its live simulation ran (None: before versions)")
    confirms: int | None = Field(None, description="the model version this sweep confirms, if any")
    confirmation: dict | None = Field(None, description="baseline vs the confirmed version on this sweep's data")


class SweepListItem(_Record):
    id: int
    label: str
    state: SweepState
    reason: str | None
    software_version: str
    created_at: str
    started_at: str | None
    finished_at: str | None
    updated_at: str
    progress: Counts


class Started(_Record):
    id: int


class Requested(_Record):
    id: int
    requested: str


class Aborted(Requested):
    ended: bool = Field(description="the sweep has ended (outputs at 0 V, state recorded) when the call returned")
    state: SweepState


class EstopDone(_Record):
    estop: bool
    aborted_sweep: int | None


# ------------------------------------------------------------------ builders


SUMMARY_DIGITS = 10  # significant digits of a figure in the sweep resource (the point resource has all 17)


def _short(x):
    return float(f"{x:.{SUMMARY_DIGITS}g}") if isinstance(x, float) else x


def _summary(m: dict | None) -> MetricSummary | None:
    """A point's figures for the sweep resource, to 10 significant digits: a relative 5e-11, far
    below any measurement's resolution (the chain's is ~5e-3), and a third of the resource's size."""
    if not m:
        return None
    s = m.get("summary") or {}
    return MetricSummary(**{k: _short(s.get(k)) for k in METRIC_KEYS})


def _with_curves(m: dict | None) -> MetricCurves | None:
    if not m:
        return None
    s, c = m.get("summary") or {}, m.get("curves") or {}
    return MetricCurves(**{k: s.get(k) for k in METRIC_KEYS}, **{k: c.get(k) for k in CURVE_KEYS})


def _runs(runs: list[dict]) -> list[RunInfo]:
    return [RunInfo(**{k: r[k] for k in ("valves", "file_name", "n_samples", "sample_rate_hz")}) for r in runs]


def point_summary(p: dict) -> PointSummary:
    return PointSummary(
        index=p["index"], frequency_hz=p["frequency_hz"], command_pct=p["command_pct"], state=p["state"],
        reason=p["reason"], runs=[r["valves"] for r in p["runs"]],
        measured=_summary(p["metrics"].get("measured")), simulated=_summary(p["metrics"].get("simulated")),
        target=p.get("target"),
    )


def point_detail(sweep_id: int, p: Mapping[str, Any]) -> PointDetail:
    return PointDetail(
        sweep_id=sweep_id, index=p["index"], frequency_hz=p["frequency_hz"], command_pct=p["command_pct"],
        state=p["state"], reason=p["reason"], updated_at=p["updated_at"], runs=_runs(p["runs"]),
        measured=_with_curves(p["metrics"].get("measured")), simulated=_with_curves(p["metrics"].get("simulated")),
    )


def progress_of(raw: Mapping[str, Any], plc_period: float) -> Progress:
    """Progress from what is stored: counts of the points, the point being measured (a live
    sweep's ``running`` point; its single run stored means the dual one is on) and, from the
    pace of the finished points, the time left."""
    points = raw["points"]
    done = sum(p["state"] == PointState.done for p in points)
    failed = sum(p["state"] == PointState.failed for p in points)
    out = Progress(done=done, failed=failed, total=len(points))
    if raw["state"] not in LIVE_SWEEP_STATES:
        return out
    running = [p for p in points if p["state"] == PointState.running]
    if running:
        p = running[0]
        have = {r["valves"] for r in p["runs"]}
        run = None if Valves.dual in have else (Valves.dual if Valves.single in have else Valves.single)
        out.current = CurrentPoint(index=p["index"], frequency_hz=p["frequency_hz"], command_pct=p["command_pct"], run=run)
    periods = (raw.get("request") or {}).get("periods")
    finished = [p for p in points if p["state"] in (PointState.done, PointState.failed)]
    if not (isinstance(periods, int) and finished and raw.get("started_at")):
        return out
    try:
        started = datetime.fromisoformat(raw["started_at"])
        last = max(datetime.fromisoformat(p["updated_at"]) for p in finished)
    except ValueError:
        return out
    rig_done = sum(nominal_point_s(p["frequency_hz"], periods, plc_period) for p in finished)
    rig_left = sum(nominal_point_s(p["frequency_hz"], periods, plc_period)
                   for p in points if p["state"] in (PointState.pending, PointState.running))
    elapsed = (last - started).total_seconds()
    left = sum(p["state"] in (PointState.pending, PointState.running) for p in points)
    eta = eta_s(elapsed, rig_done, len(finished), rig_left, left)  # rig.sweep.eta: one rule with the runner's
    if eta is None:
        return out
    out.eta_s = round(eta, 1)
    out.eta_at = last.isoformat(timespec="milliseconds")
    out.expected_end_at = (last + timedelta(seconds=eta)).isoformat(timespec="milliseconds")
    return out


def diagnosis_summary(d: dict | None) -> dict | None:
    """The diagnosis without its per-run and per-point tables (``gain.per_point`` alone is ~400
    bytes a point): those are in ``/api/sweeps/{id}/diagnosis``."""
    if d is None:
        return None
    out = {k: d[k] for k in DIAGNOSIS_SUMMARY_KEYS if k in d}
    if isinstance(out.get("gain"), dict):
        out["gain"] = {k: v for k, v in out["gain"].items() if k != "per_point"}
    return out


def sweep_view(raw: Mapping[str, Any], plc_period: float, diagnosis: dict | None, overlay: tuple[str, str] | None = None) -> SweepView:
    """``overlay``: (state, reason) of a sweep that ended while the store refused to record it."""
    state, reason = raw["state"], raw["reason"]
    if overlay is not None and state in LIVE_SWEEP_STATES:
        state, reason = overlay
    return SweepView(
        id=raw["id"], label=raw["label"], state=state, reason=reason, created_at=raw["created_at"],
        started_at=raw["started_at"], finished_at=raw["finished_at"], software_version=raw["software_version"],
        plc_identity=raw["plc_identity"], request=raw["request"],
        progress=progress_of({**raw, "state": state}, plc_period),
        points=[point_summary(p) for p in raw["points"]],
        diagnosis=diagnosis_summary(diagnosis),
    )


def list_item(s: Mapping[str, Any]) -> SweepListItem:
    counts = s["points"]
    return SweepListItem(
        **{k: s[k] for k in ("id", "label", "state", "reason", "software_version", "created_at", "started_at",
                             "finished_at", "updated_at")},
        progress=Counts(done=counts.get("done", 0), failed=counts.get("failed", 0), total=sum(counts.values())),
    )
