"""Diagnosis of a measured sweep: which model extension (model.md §6) explains it (docs/diagnosis.md).

``diagnose(runs, params) -> Diagnosis``; ``Diagnosis.to_dict()`` is the JSON of
``rig diagnose --json`` and of the service's ``POST /api/sweeps/{id}/diagnose``.
Imported lazily so that ``rig --help`` does not load the model.
"""

from __future__ import annotations

__all__ = ["diagnose", "Diagnosis", "DiagnosisInputError", "load_sweep", "write_report", "render_report"]


def __getattr__(name: str):
    if name in ("diagnose", "Diagnosis"):
        from rig.diagnose import diagnosis

        return getattr(diagnosis, name)
    if name == "DiagnosisInputError":
        from rig.protocol.errors import DiagnosisInputError

        return DiagnosisInputError
    if name == "load_sweep":
        from rig.diagnose.load import load_sweep

        return load_sweep
    if name in ("write_report", "render_report"):
        from rig.diagnose import report

        return getattr(report, name)
    raise AttributeError(f"module 'rig.diagnose' has no attribute {name!r}")
