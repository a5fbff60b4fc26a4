"""The rig service: one object that owns the store, the rig driver, the export inbox,
the live simulator and the sweep runner, and answers the API's questions.
"""

from __future__ import annotations

import io
import logging
import threading
import time
import tempfile
import zipfile
from pathlib import Path

import pydantic_core

from rig import __version__
from rig.errors import RigError
from rig.model.params import RigParams
from rig.settings import Settings
from rig.store import Store
from rig.store.errors import NotFoundError
from rig.sweep.driver import RigDriver
from rig.sweep.events import EventBus
from rig.sweep.inbox import ExportInbox
from rig.sweep.paths import BadPath, NotFound, PathOutsideRoot, check_folder_in_root, resolve_in_root  # noqa: F401 (re-exported)
from rig.sweep.request import SweepRequest
from rig.sweep.runner import RunnerSettings, SweepConflict, SweepRunner
from rig.sweep.simulator import LiveSimulator

log = logging.getLogger(__name__)

METRIC_KEYS = ("amp_single_mm", "amp_dual_mm", "improvement", "peak_bias_gain")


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
            RunnerSettings(s.export_timeout_s, s.run_timeout_factor, s.run_timeout_margin_s, s.on_point_failure,
                           recover_timeout_s=s.recover_timeout_s),
        )
        self.diagnoses: dict[int, dict] = {}
        self._view_lock = threading.Lock()
        self._views: dict[int, tuple[int, dict, list[dict]]] = {}  # sweep id -> (bus version, stored, points)
        self._plc_status: tuple[float, dict] | None = None
        self._points_json: dict[int, tuple[list, bytes]] = {}  # sweep id -> (the cached points, their JSON)

    # ------------------------------------------------------------ queries

    PLC_STATUS_TTL_S = 0.1

    def plc_status(self) -> dict:
        """The driver's status, at most 100 ms old: many pollers must not crowd the PLC's main link,
        which the runner needs for its commands."""
        with self._view_lock:
            hit = self._plc_status
            if hit is not None and time.monotonic() - hit[0] < self.PLC_STATUS_TTL_S:
                return hit[1]
        try:
            plc = self.driver.status()
        except Exception as err:  # health must answer even when the PLC does not
            plc = {"connected": False, "error": str(err)}
        with self._view_lock:
            self._plc_status = (time.monotonic(), plc)
        return plc

    def health(self) -> dict:
        plc = self.plc_status()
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

    def _stored_sweep(self, sweep_id: int) -> tuple[dict, list[dict]]:
        """The stored sweep and its point views, cached until the next event.

        Every store write of the runner is followed by an event on the bus, so
        the bus's last id is a version of what is stored: a dashboard's many
        polls decode the metrics JSON once per change, not once per poll (it
        is the bulk of a GET, and the store's lock is held meanwhile)."""
        version = self.bus.last_id  # read before the store: a write after this bumps it
        with self._view_lock:
            hit = self._views.get(sweep_id)
            if hit is not None and hit[0] == version:
                return hit[1], hit[2]
        try:
            raw = self.store.get_sweep(sweep_id)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None
        points = self._point_views(raw)
        with self._view_lock:
            self._views[sweep_id] = (version, raw, points)
            while len(self._views) > 8:
                self._views.pop(next(iter(self._views)))
        return raw, points

    def sweep(self, sweep_id: int) -> dict:
        raw, points = self._stored_sweep(sweep_id)
        return self._sweep_view(sweep_id, raw, points)

    def sweep_json(self, sweep_id: int) -> bytes:
        """``sweep()`` as JSON, for the API. The points (the bulk: every curve of every point) are
        serialised once per change; a poll only serialises the small live part around them. One
        serialisation of a large sweep holds the interpreter lock for milliseconds, and a crowd of
        pollers doing it every time delayed the PLC heartbeat (docs/reliability.md)."""
        raw, points = self._stored_sweep(sweep_id)
        with self._view_lock:
            hit = self._points_json.get(sweep_id)
        if hit is None or hit[0] is not points:
            hit = (points, pydantic_core.to_json(points))  # NaN/inf become null, as FastAPI would do
            with self._view_lock:
                self._points_json[sweep_id] = hit
                while len(self._points_json) > 8:
                    self._points_json.pop(next(iter(self._points_json)))
        view = self._sweep_view(sweep_id, raw, [])
        del view["points"]
        head = pydantic_core.to_json(view)
        return head[:-1] + b',"points":' + hit[1] + b"}"

    @staticmethod
    def _point_views(raw: dict) -> list[dict]:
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
        return points

    def _sweep_view(self, sweep_id: int, raw: dict, points: list[dict]) -> dict:
        live = self.runner.progress(sweep_id)
        done = sum(1 for p in points if p["state"] == "done")
        failed = sum(1 for p in points if p["state"] == "failed")
        progress = live or {"done": done, "failed": failed, "total": len(points), "eta_s": None, "current": None}
        state, reason = raw["state"], raw["reason"]
        unrecorded = self.runner.unrecorded.get(sweep_id)
        if unrecorded is not None and state in ("queued", "running", "paused"):
            state, reason = unrecorded  # the sweep ended, but the store refused to record it
        return {
            "id": raw["id"],
            "label": raw["label"],
            "state": state,
            "reason": reason,
            "created_at": raw["created_at"],
            "started_at": raw["started_at"],
            "finished_at": raw["finished_at"],
            "software_version": raw["software_version"],
            "plc_identity": raw["plc_identity"],
            "request": raw["request"],
            "progress": progress,
            "points": points,
            "diagnosis": self.stored_diagnosis(sweep_id),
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
        """Diagnose a stored sweep; the result is kept in the sweep's event log, so it survives a restart."""
        from rig.diagnose import diagnose

        self.sweep(sweep_id)  # 404 for an unknown id
        active = self.runner.active_id
        if active is not None:
            # The fit keeps both cores busy for seconds; on the rig's machine that is
            # time taken from the heartbeat and the live simulation.
            raise SweepConflict(f"sweep {active} is running; diagnose when no sweep runs")
        runs = self.store.sweep_runs(sweep_id)
        if not runs:
            raise RigError(f"sweep {sweep_id} has no measured runs to diagnose")
        result = diagnose(runs, self.params).to_dict()
        self.store.log_event(sweep_id, "diagnosis", result)
        self.diagnoses[sweep_id] = result
        return result

    def stored_diagnosis(self, sweep_id: int) -> dict | None:
        if sweep_id not in self.diagnoses:
            found = [e["payload"] for e in self.store.events(sweep_id) if e["kind"] == "diagnosis"]
            self.diagnoses[sweep_id] = found[-1] if found else None
        return self.diagnoses[sweep_id]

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
        """A folder named by a client, which must stay inside the configured export root (rig.sweep.paths)."""
        return resolve_in_root(self.settings.service.export_root, name)

    def _check_folder_in_root(self, folder: Path) -> None:
        """No entry of a folder to import may lead out of the root: no symlink out, no hard link (rig.sweep.paths)."""
        check_folder_in_root(self.settings.service.export_root, folder)

    def import_folder(self, name: str) -> int:
        from rig.vibxpert.sweep_folder import read_sweep

        from rig.store import FolderRun

        folder = self.resolve_in_root(name)
        self._check_folder_in_root(folder)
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
