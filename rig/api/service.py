"""The API process's side of the service: it reads the store (read-only, SQLite in WAL mode) to
answer every GET, follows the store's live event log for the SSE listeners, and sends each command
to the rig process over the local channel (rig.protocol.channel, rig.protocol.wire). It holds no PLC
client, no runner and no writable store, so several API processes may run side by side.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import tempfile
import threading
import time
import zipfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pydantic_core

from rig import __version__
from rig.errors import RigError
from rig.model.params import RigParams
from rig.protocol.events import LogKind
from rig.settings import Settings
from rig.store import Store
from rig.store.errors import NotFoundError
from rig.store.model_versions import live_sweep
from rig.store.records import EventRecord
from rig.protocol import wire
from rig.api.channel import RigChannel
from rig.protocol.channel import RigUnavailable
from rig.protocol.wire import ABORT_WAIT_S
from rig.api.confirmation import with_model_versions
from rig.sweep.events import EventBus, StoreTail
from rig.sweep.model_versions import ModelVersions, check_overlay
from rig.sweep.paths import BadPath, NotFound, PathOutsideRoot, check_folder_in_root, resolve_in_root  # noqa: F401 (re-exported)
from rig.protocol.request import SweepRequest
from rig.sweep.unrecorded import UnrecordedEnds, unrecorded_path
from rig.api.views import PointDetail, SweepView, list_item, point_detail, sweep_view

log = logging.getLogger(__name__)

def etag_of(body: bytes) -> str:
    """A strong ETag: a digest of the exact bytes sent."""
    return '"' + hashlib.blake2b(body, digest_size=12).hexdigest() + '"'


class RigService:
    """``supervisor`` (optional): the rig process's supervisor, for health (its pid and restarts)."""

    def __init__(self, settings: Settings, params: RigParams, channel: RigChannel, store: Store | None = None,
                 supervisor=None):
        self.settings = settings
        self.params = params
        self.channel = channel
        self.supervisor = supervisor
        database = settings.service.database
        self.store = store or Store(database, readonly=True)
        # a connection of its own for the cheap change check (PRAGMA data_version), so that the
        # check never waits for the store's lock held by a rebuild in another thread
        self._changes = Store(database, readonly=True)
        self.bus = EventBus()
        self.tail = StoreTail(Store(database, readonly=True), self.bus).start()
        self.unrecorded = UnrecordedEnds(unrecorded_path(self.store.path))
        self._view_lock = threading.Lock()
        # sweep id -> (store version + overlay, view, its JSON, its ETag, the change token it was
        # last checked at); the store is the only source
        self._views: dict[int, tuple[tuple, SweepView, bytes, str, tuple]] = {}
        # (sweep, index) -> (version, JSON, ETag, change token)
        self._point_views: dict[tuple[int, int], tuple[str, bytes, str, tuple]] = {}
        self._list: tuple[tuple, bytes, str] | None = None  # (change token, JSON, ETag)
        self._rig_status: tuple[float, dict] | None = None
        self._status_refreshing = False
        self._estop_auth = None  # share_estop_auth
        self._calls = ThreadPoolExecutor(max_workers=2, thread_name_prefix="rig-diagnose")
        # model versions: read here from the store, made and activated by the rig process
        self.models = RemoteModelVersions(
            ModelVersions(self.store, params, lambda: self.rig_status()["active_sweep"], __version__), channel)

    # ------------------------------------------------------------ queries

    RIG_STATUS_TTL_S = 0.1
    RIG_STATUS_STALE_S = 2.0  # while one call to the rig process is under way, others get an answer this old at most
    ABORT_WAIT_S = ABORT_WAIT_S
    START_WAIT_S = 300.0  # a start's model runs (target plan, end-stop check) are the rig process's
    VIEW_CACHE = 16
    POINT_CACHE = 64

    def rig_status(self) -> dict:
        """The rig process's own status (PLC, export folder, active sweep), at most 100 ms old: a
        crowd of pollers costs the rig process at most ten status reads a second per API process.
        One caller at a time asks; while it waits, the others get the previous answer (at most
        ``RIG_STATUS_STALE_S`` old) instead of each asking the rig process too."""
        with self._view_lock:
            hit = self._rig_status
            if hit is not None:
                age = time.monotonic() - hit[0]
                # fresh, or one caller is asking the rig process: the others take the last answer meanwhile
                if age < self.RIG_STATUS_TTL_S or (self._status_refreshing and age < self.RIG_STATUS_STALE_S):
                    return hit[1]
            self._status_refreshing = True
        try:
            status = wire.RigStatus.model_validate(self.channel.call(wire.StatusQuery(), timeout=5.0)).model_dump()
        except (RigUnavailable, RigError) as err:  # health must answer even when the rig process does not
            status = {"pid": None, "plc": {"connected": False, "error": str(err)}, "export_folder": None,
                      "active_sweep": None, "diagnosing": None, "interrupted_on_startup": None, "estop_listener": None,
                      "presence": None}
        finally:
            with self._view_lock:
                self._status_refreshing = False
        with self._view_lock:
            self._rig_status = (time.monotonic(), status)
        return status

    def plc_status(self) -> dict:
        return self.rig_status()["plc"]

    def fresh_health(self, max_age_s: float | None = None) -> dict | None:
        """Health from the cached status of the rig process when it is at most ``max_age_s``
        old (default ``RIG_STATUS_TTL_S``; no call to make), else None."""
        with self._view_lock:
            hit = self._rig_status
        limit = self.RIG_STATUS_TTL_S if max_age_s is None else max_age_s
        if hit is None or time.monotonic() - hit[0] >= limit:
            return None
        return self.health(hit[1])

    def health(self, rig: dict | None = None) -> dict:
        rig = rig if rig is not None else self.rig_status()
        out = {
            "version": __version__,
            "plc": rig["plc"],
            "export_folder": rig["export_folder"],
            "active_sweep": rig["active_sweep"],
            "diagnosing": rig["diagnosing"],
            # None while the rig process does not answer: unknown, not "none were interrupted"
            "interrupted_on_startup": rig["interrupted_on_startup"],
            # the e-stop's own listener in the rig process (POST /estop on this port, bearer token)
            "estop_listener": rig.get("estop_listener"),
            # the operator's presence (POST /presence on the listener): which sweep needs it, how fresh it is
            "presence": rig.get("presence"),
            "event_listeners": self.bus.listener_count,
            # answered: the fields above come from the rig process itself (False: it did not answer
            # the status call, e.g. while it restarts; the supervisor's pid below may already be set)
            "rig_process": {"pid": rig["pid"], "answered": rig["pid"] is not None, "event_log_error": self.tail.error},
            "api_process": {"pid": os.getpid()},  # which API worker answered (rig serve --workers N)
        }
        if self.supervisor is not None:
            out["rig_process"].update(self.supervisor.info())
        return out

    def list_sweeps(self) -> list[dict]:
        return [list_item(s).model_dump(mode="json") for s in self.store.list_sweeps()]

    def change_token(self) -> tuple:
        """Changes whenever anything the readers show may have changed: a commit of the rig
        process (``Store.data_version``) or the file of unrecorded ends. It reads no table (a
        few microseconds), so a poll of an unchanged resource costs no query beyond it."""
        try:
            mtime = self.unrecorded.path.stat().st_mtime_ns
        except OSError:
            mtime = None
        return self._changes.data_version(), mtime

    def list_json(self) -> bytes:
        return self.list_json_etag()[0]

    def list_json_etag(self) -> tuple[bytes, str]:
        """The list as JSON and its ETag, built once per change of the store."""
        change = self.change_token()
        hit = self._list
        if hit is not None and hit[0] == change:
            return hit[1], hit[2]
        body = pydantic_core.to_json([list_item(s) for s in self.store.list_sweeps()])
        self._list = (change, body, etag_of(body))
        return body, self._list[2]

    def fresh_list(self) -> tuple[bytes, str] | None:
        """The cached list when nothing changed since it was built, else None (no query)."""
        hit = self._list
        return (hit[1], hit[2]) if hit is not None and hit[0] == self.change_token() else None

    def fresh_sweep(self, sweep_id: int) -> tuple[bytes, str] | None:
        """The cached sweep resource and its ETag when nothing changed since it was last checked,
        else None (then ``sweep_json`` checks the versions and rebuilds if needed)."""
        with self._view_lock:
            hit = self._views.get(sweep_id)
        return (hit[2], hit[3]) if hit is not None and hit[4] == self.change_token() else None

    def fresh_point(self, sweep_id: int, index: int) -> tuple[bytes, str] | None:
        with self._view_lock:
            hit = self._point_views.get((sweep_id, index))
        return (hit[1], hit[2]) if hit is not None and hit[3] == self.change_token() else None

    def _version(self, sweep_id: int) -> str:
        try:
            return self.store.sweep_version(sweep_id)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None

    def _cached_view(self, sweep_id: int) -> tuple[SweepView, bytes, str]:
        """The sweep resource, built from the store once per stored change.

        The key is the store's own version of the sweep (``Store.sweep_version``), so a
        crowd of pollers costs a few index lookups each, and a reader in another process
        sees the same versions. An end the store refused to keep (rig.sweep.unrecorded, a file
        beside the store) is part of the key: it is the one thing the store cannot tell."""
        change = self.change_token()  # first: a commit after it makes the next check miss
        overlay = self.unrecorded.get(sweep_id)
        key = (self._version(sweep_id), overlay, live_sweep(self.store))  # a confirmation waits for a live sweep
        with self._view_lock:
            hit = self._views.get(sweep_id)
            if hit is not None and hit[0] == key:
                self._views[sweep_id] = (*hit[:4], change)
                return hit[1], hit[2], hit[3]
        try:
            raw = self.store.sweep_outline(sweep_id)
        except NotFoundError:
            raise NotFound(f"there is no sweep {sweep_id}") from None
        view = sweep_view(raw, self.params.plc_period, self.stored_diagnosis(sweep_id), overlay)
        view = with_model_versions(view, self.store, self.params)  # the version it ran, its confirmation
        body = view.model_dump_json().encode()
        etag = etag_of(body)
        with self._view_lock:
            self._views[sweep_id] = (key, view, body, etag, change)
            while len(self._views) > self.VIEW_CACHE:
                self._views.pop(next(iter(self._views)))
        return view, body, etag

    def sweep(self, sweep_id: int) -> dict:
        return self._cached_view(sweep_id)[0].model_dump(mode="json")

    def sweep_json(self, sweep_id: int) -> tuple[bytes, str]:
        """The sweep resource as JSON, and its ETag."""
        _, body, etag = self._cached_view(sweep_id)
        return body, etag

    def point(self, sweep_id: int, index: int) -> PointDetail:
        try:
            return point_detail(sweep_id, self.store.get_point(sweep_id, index))
        except NotFoundError as err:
            raise NotFound(err.detail) from None

    def point_json(self, sweep_id: int, index: int) -> tuple[bytes, str]:
        """A point's resource as JSON and its ETag, built once per stored change of the point
        (decoding and checking 2 x 6 curves of 400 values costs ~8 ms of CPU; a hit ~0.2 ms).
        Keyed by the point's own version: the other points' progress and the sweep's events
        (several a second during a sweep) leave a finished point's cached answer as it is."""
        key = (sweep_id, index)
        change = self.change_token()
        try:
            version = self.store.point_version(sweep_id, index)
        except NotFoundError as err:
            raise NotFound(err.detail) from None
        with self._view_lock:
            hit = self._point_views.get(key)
            if hit is not None and hit[0] == version:
                self._point_views[key] = (*hit[:3], change)
                return hit[1], hit[2]
        body = self.point(sweep_id, index).model_dump_json().encode()
        etag = etag_of(body)
        with self._view_lock:
            self._point_views[key] = (version, body, etag, change)
            while len(self._point_views) > self.POINT_CACHE:
                self._point_views.pop(next(iter(self._point_views)))
        return body, etag

    def events(self, sweep_id: int) -> list[EventRecord]:
        self._version(sweep_id)  # 404 for an unknown id
        return self.store.events(sweep_id)

    # ------------------------------------------------------------ control: over the channel to the rig process

    def start_sweep(self, request: SweepRequest, confirms: int | None = None) -> int:
        # the rig process creates no sweep once the wait below is over (less a margin for the answer)
        call = wire.StartSweep(request=request, confirms=confirms,  # confirms: a model version
                               deadline_unix=time.time() + self.START_WAIT_S - 1.0)
        try:
            # the rig process runs the model before it answers (the target plan, the end-stop check
            # over whole runs: ~15 s for 200-period runs on the paper grid): a long grid waits for it
            return wire.StartResult.model_validate(self.channel.call(call, timeout=self.START_WAIT_S)).id
        finally:
            self._expire_status()

    def pause(self, sweep_id: int) -> None:
        try:
            self.channel.call(wire.SweepCommand(op="pause", sweep_id=sweep_id))
        finally:
            self._expire_status()

    def resume(self, sweep_id: int) -> None:
        try:
            self.channel.call(wire.SweepCommand(op="resume", sweep_id=sweep_id))
        finally:
            self._expire_status()

    def abort(self, sweep_id: int) -> dict:
        """Outputs to 0 V at once, then wait (up to ``ABORT_WAIT_S``, in the rig process) until the
        sweep has ended and its end is stored; the state comes from the store."""
        try:
            r = wire.AbortResult.model_validate(
                self.channel.call(wire.SweepCommand(op="abort", sweep_id=sweep_id), timeout=self.ABORT_WAIT_S + 10))
        finally:
            self._expire_status()
        return {**r.model_dump(), "state": self._cached_view(sweep_id)[0].state}

    def share_estop_auth(self, provider) -> None:
        """Give the rig process's e-stop listener the token's hash (``provider()``: the fields of
        wire.EstopAuth), now and, through the supervisor, to every restarted rig process. Called
        again after each rotation: the call returns once the rig process holds the new hash."""
        self._estop_auth = provider
        if self.supervisor is not None:
            self.supervisor.estop_auth = provider
        try:
            self.channel.call(wire.EstopAuth(**provider()), timeout=5.0)
        except Exception as err:  # noqa: BLE001 - restarting: the supervisor hands the hash to the new rig process
            log.warning("the e-stop listener did not get the token's hash now (%s); a restarted rig "
                        "process gets it at start", err)

    def known_estop_port(self) -> int | None:
        """The e-stop listener's port as last heard (no call to the rig process)."""
        if self.supervisor is not None and self.supervisor.estop_port:
            return self.supervisor.estop_port
        with self._view_lock:
            hit = self._rig_status
        listener = (hit[1].get("estop_listener") or {}) if hit is not None else {}
        return listener.get("port")

    def estop(self) -> dict:
        """Over the e-stop's own socket to its own thread in the rig process (rig.sweep.channel.EstopServer)."""
        try:
            return self.channel.estop().model_dump()
        finally:
            self._expire_status()

    # How long POST /api/estop waits for the rig process's answer. On the event loop's own I/O the
    # wait blocks nothing, so it is as long as the dashboard's wait for the PLC's confirmation: a
    # slow but delivered e-stop (a loaded machine took over 1 s) is answered 200, not "not known".
    ESTOP_WAIT_S = 3.0

    async def estop_async(self) -> dict:
        """``estop`` without blocking the caller's event loop (rig.api.channel.RigChannel.estop_async)."""
        try:
            return (await self.channel.estop_async(timeout=self.ESTOP_WAIT_S)).model_dump()
        finally:
            self._expire_status()

    def reset(self) -> None:
        try:
            self.channel.call(wire.ResetPlc())
        finally:
            self._expire_status()

    def _expire_status(self) -> None:
        """After a command of this process the cached status of the rig process is out of date:
        the next health poll asks for a new one rather than showing the state before the command
        (the stale answer is only for the polls that arrive while another one is asking)."""
        with self._view_lock:
            if self._rig_status is not None:
                self._rig_status = (float("-inf"), self._rig_status[1])

    # ------------------------------------------------------------ diagnosis

    def begin_diagnosis(self, sweep_id: int) -> Future:
        """Ask the rig process to diagnose a stored sweep (in its diagnosis process, one at a time,
        never beside a sweep); the future resolves with the result, stored by then, or the refusal."""
        self._version(sweep_id)  # 404 for an unknown id
        return self._calls.submit(self.channel.call, wire.DiagnoseSweep(sweep_id=sweep_id), 3600.0)

    def diagnose(self, sweep_id: int) -> dict:
        """Diagnose and wait for the result (for callers without an event loop)."""
        return self.begin_diagnosis(sweep_id).result()

    def full_diagnosis(self, sweep_id: int) -> dict:
        self._version(sweep_id)  # 404 for an unknown id
        d = self.stored_diagnosis(sweep_id)
        if d is None:
            raise NotFound(f"sweep {sweep_id} has no diagnosis yet (POST /api/sweeps/{sweep_id}/diagnose)")
        return d

    def stored_diagnosis(self, sweep_id: int) -> dict | None:
        found = self.store.last_event(sweep_id, LogKind.diagnosis)
        return None if found is None else {"id": found["id"], **found["payload"]}

    # ------------------------------------------------------------ sweep folders

    def export_zip(self, sweep_id: int) -> bytes:
        from rig.vibxpert.sweep_folder import write_sweep

        self._version(sweep_id)  # 404 for an unknown id
        runs = self.store.sweep_runs(sweep_id)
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
        """The rig process stores the folder (it holds the only writable store)."""
        return wire.StartResult.model_validate(self.channel.call(wire.ImportFolder(folder=name), timeout=120.0)).id

    def close(self) -> None:
        self._calls.shutdown(wait=False, cancel_futures=True)
        self.tail.close()
        self.tail.store.close()
        self.store.close()
        self._changes.close()


class RemoteModelVersions:
    """The API process's model versions: every read from its own (read-only) store, every change
    (make, activate, adopt a file) carried out by the rig process, which holds the writable store and
    knows whether a sweep runs. Same methods as ``rig.sweep.model_versions.ModelVersions``."""

    def __init__(self, local: ModelVersions, channel: RigChannel):
        self.local = local
        self.channel = channel
        self.baseline = local.baseline

    def get(self, model_id: int):
        return self.local.get(model_id)

    def params_of(self, model_id: int) -> RigParams:
        return self.local.params_of(model_id)

    def list(self) -> dict:
        return self.local.list()

    def one(self, model_id: int) -> dict:
        return self.local.one(model_id)

    def default_grid(self, confirms: int) -> dict:
        return self.local.default_grid(confirms)

    def create_manual(self, parameters: dict, label: str, created_by: str) -> dict:
        # the rig process checks again (against its baseline); checking here first gives the same one-line
        # 422 for a value no JSON line can carry (NaN, an infinity) and spares the channel a hopeless call
        parameters = check_overlay(parameters, self.baseline, "parameters")
        vid = self.channel.call(wire.CreateModel(parameters=parameters, label=label, created_by=created_by))["id"]
        return self.local.one(vid)

    def create_from_diagnosis(self, diagnosis_id: int, created_by: str, label: str | None = None) -> dict:
        vid = self.channel.call(wire.CreateModel(from_diagnosis=diagnosis_id, label=label or "", created_by=created_by))["id"]
        return self.local.one(vid)

    def activate(self, model_id: int, by: str) -> dict:
        self.channel.call(wire.ActivateModel(model_id=model_id, by=by))
        return self.local.one(model_id)

    def adopt_overlay(self, overlay: dict, label: str, by: str) -> int:
        return int(self.channel.call(wire.AdoptModelFile(overlay=overlay, label=label, by=by))["id"])
