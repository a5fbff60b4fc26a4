"""The rig service: one object that owns the store, the rig driver, the export inbox,
the live simulator and the sweep runner, and answers the API's questions.
"""

from __future__ import annotations

import io
import logging
import tempfile
import zipfile
from pathlib import Path

from rig import __version__
from rig.errors import RigError
from rig.model.params import RigParams
from rig.settings import Settings
from rig.store import Store
from rig.store.errors import NotFoundError
from rig.sweep.driver import RigDriver
from rig.sweep.events import EventBus
from rig.sweep.inbox import ExportInbox
from rig.sweep.request import SweepRequest
from rig.sweep.runner import RunnerSettings, SweepRunner
from rig.sweep.simulator import LiveSimulator

log = logging.getLogger(__name__)

METRIC_KEYS = ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain")


class NotFound(RigError):
    pass


class PathOutsideRoot(RigError):
    pass


def _metrics_view(m: dict | None) -> dict | None:
    if not m:
        return None
    s, c = m.get("summary", {}), m.get("curves") or {}
    out = {k: s.get(k) for k in METRIC_KEYS}
    if c:
        out["bias_gain"] = c.get("bias_gain")
        out["gain_s"] = c.get("gain_s")
        out["gain_d"] = c.get("gain_d")
        out["x_single_mm"] = c.get("x_single_mm")
        out["x_dual_mm"] = c.get("x_dual_mm")
        out["t_s"] = c.get("t_s")
    return out


class RigService:
    def __init__(self, settings: Settings, params: RigParams, driver: RigDriver, store: Store | None = None):
        self.settings = settings
        self.params = params
        self.driver = driver
        self.bus = EventBus()
        self.store = store or Store(settings.service.database)
        self.interrupted = self.store.mark_interrupted_on_startup()
        for sid in self.interrupted:
            log.warning("sweep %s was running when the service stopped; it is now 'interrupted'", sid)
        self.inbox = ExportInbox(settings.service.export_dir).start()
        self.simulator = LiveSimulator(params)
        s = settings.sweep
        self.runner = SweepRunner(
            self.store,
            driver,
            self.inbox,
            self.simulator,
            self.bus,
            params,
            RunnerSettings(s.export_timeout_s, s.run_timeout_factor, s.run_timeout_margin_s, s.on_point_failure),
        )
        self.diagnoses: dict[int, dict] = {}

    # ------------------------------------------------------------ queries

    def health(self) -> dict:
        try:
            plc = self.driver.status()
        except Exception as err:  # health must answer even when the PLC does not
            plc = {"connected": False, "error": str(err)}
        return {
            "version": __version__,
            "plc": plc,
            "export_folder": self.inbox.state(),
            "active_sweep": self.runner.active_id,
            "interrupted_on_startup": self.interrupted,
            "event_listeners": self.bus.listener_count,
        }

    def list_sweeps(self) -> list[dict]:
        out = []
        for s in self.store.list_sweeps():
            counts = s.pop("points")
            s["progress"] = {"done": counts.get("done", 0), "failed": counts.get("failed", 0), "total": sum(counts.values())}
            out.append(s)
        return out

    def sweep(self, sweep_id: int) -> dict:
        try:
            raw = self.store.get_sweep(sweep_id)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None
        points = []
        for p in raw["points"]:
            points.append({
                "index": p["index"],
                "frequency_hz": p["frequency_hz"],
                "command_pct": p["command_pct"],
                "state": p["state"],
                "reason": p["reason"],
                "runs": [{k: r[k] for k in ("valves", "file_name", "n_samples", "sample_rate_hz")} for r in p["runs"]],
                "measured": _metrics_view(p["metrics"].get("measured")),
                "simulated": _metrics_view(p["metrics"].get("simulated")),
            })
        live = self.runner.progress(sweep_id)
        done = sum(1 for p in points if p["state"] == "done")
        failed = sum(1 for p in points if p["state"] == "failed")
        progress = live or {"done": done, "failed": failed, "total": len(points), "eta_s": None, "current": None}
        return {
            "id": raw["id"],
            "label": raw["label"],
            "state": raw["state"],
            "reason": raw["reason"],
            "created_at": raw["created_at"],
            "started_at": raw["started_at"],
            "finished_at": raw["finished_at"],
            "software_version": raw["software_version"],
            "plc_identity": raw["plc_identity"],
            "request": raw["request"],
            "progress": progress,
            "points": points,
            "diagnosis": self.diagnoses.get(sweep_id),
        }

    def events(self, sweep_id: int) -> list[dict]:
        return self.store.events(sweep_id)

    # ------------------------------------------------------------ control

    def start_sweep(self, request: SweepRequest) -> int:
        snapshot = {"model": self.params.model_dump(mode="json"), "service": self.settings.model_dump(mode="json", exclude={"service": {"api_token"}})}
        return self.runner.start(request, snapshot, __version__)

    def pause(self, sweep_id: int) -> None:
        self.runner.pause(sweep_id)

    def resume(self, sweep_id: int) -> None:
        self.runner.resume(sweep_id)

    def abort(self, sweep_id: int) -> None:
        self.runner.abort(sweep_id)

    def estop(self) -> dict:
        sid = self.runner.estop()
        return {"estop": True, "aborted_sweep": sid}

    def reset(self) -> None:
        if self.runner.active_id is not None:
            raise RigError("a sweep is active; abort it before resetting the PLC")
        self.driver.reset()

    # ------------------------------------------------------------ diagnosis

    def diagnose(self, sweep_id: int) -> dict:
        from rig.diagnose import diagnose_runs

        self.sweep(sweep_id)  # 404 for an unknown id
        runs = self.store.sweep_runs(sweep_id)
        result = diagnose_runs(runs, self.params).to_dict()
        self.diagnoses[sweep_id] = result
        self.store.log_event(sweep_id, "diagnosis", {"cause": result.get("cause"), "parameters": result.get("parameters")})
        return result

    # ------------------------------------------------------------ sweep folders

    def export_zip(self, sweep_id: int) -> bytes:
        from rig.vibxpert.sweep_folder import SweepRun, write_sweep

        self.sweep(sweep_id)  # 404 for an unknown id
        runs = [SweepRun(r.file_name, r.frequency_hz, r.command_pct, r.valves, r.periods, r.record) for r in self.store.sweep_runs(sweep_id)]
        if not runs:
            raise RigError(f"sweep {sweep_id} has no measured runs to export")
        buf = io.BytesIO()
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) / f"sweep_{sweep_id:04d}"
            write_sweep(folder, runs)
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(folder.iterdir()):
                    z.write(f, f"{folder.name}/{f.name}")
        return buf.getvalue()

    def resolve_in_root(self, name: str) -> Path:
        """A folder named by a client, which must stay inside the configured export root."""
        root = Path(self.settings.service.export_root).resolve()
        candidate = (root / name).resolve()
        if candidate != root and root not in candidate.parents:
            raise PathOutsideRoot(f"path {name!r} leaves the sweep folder root {root}")
        return candidate

    def import_folder(self, name: str) -> int:
        from rig.vibxpert.sweep_folder import read_sweep

        from rig.store import FolderRun

        folder = self.resolve_in_root(name)
        sweep = read_sweep(folder)
        runs = [FolderRun(r.file, r.frequency_hz, r.command_pct, r.valves, r.periods, r.record) for r in sweep.runs]
        return self.store.import_sweep(
            f"import of {folder.name}", runs, request={"imported_from": str(folder)},
            config={"model": self.params.model_dump(mode="json")}, software_version=__version__,
        )

    def close(self) -> None:
        try:
            self.driver.safe_stop("service shutting down")
        finally:
            self.inbox.stop()
            self.simulator.close()
            self.store.close()
