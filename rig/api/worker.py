"""``rig serve --workers N`` (``[service] api_workers``): N uvicorn worker processes serve the API.

The ``rig serve`` main process starts the rig process once (``RigSupervisor``: PLC client,
heartbeat, e-stop, runner, the only writable store), writes the service's token record in the
channel directory (rig.auth.token_record), then runs uvicorn's own process manager
(``uvicorn.supervisors.Multiprocess``) on one listening socket. Each worker is a spawned process
that builds its app here (``create_worker_app``, an app factory): its own read-only store, its own
change check and caches (rig.api.fast_reads), its own tail of the store's event log for its SSE
listeners, a guard of the shared token record, and the client of the rig process's channel. It
learns where all that is from ``RIG_API_WORKER`` (settings without the token, model parameters,
channel directory), set by the main process; the token itself is in no environment or file.

Nothing is shared in memory between workers: every answer comes from the store or the rig
process. uvicorn's manager checks its workers every 0.5 s and starts a new one in place of one
that died (SIGKILL included); the others serve meanwhile. A worker exits when the main process
is gone (``_exit_with_parent``): the rig process has gone with it, and nothing would answer.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import threading
import time
from pathlib import Path

from rig.model.params import RigParams
from rig.settings import Settings

log = logging.getLogger("rig.api.worker")

ENV = "RIG_API_WORKER"
PROTOCOL = "rig.api.worker:GuardedProtocol"  # importable by name: uvicorn pickles its Config to each worker
PARENT_POLL_S = 0.5
GRACEFUL_S = 3  # SIGTERM: a worker closes what is still open after this


def _worker_config() -> dict:
    raw = os.environ.get(ENV)
    if not raw:
        from rig.errors import ConfigError

        raise ConfigError(f"{ENV} is not set; API workers are started by `rig serve --workers N`")
    return json.loads(raw)


def __getattr__(name: str):
    """``GuardedProtocol``: the connection bounds of rig.api.connections, built in each worker from
    its settings; ``[service] max_connections`` is shared out among the workers."""
    if name != "GuardedProtocol":
        raise AttributeError(name)
    from rig.api.connections import ConnectionLimits, connection_cap, guarded_protocol, raise_open_file_limit

    cfg = _worker_config()
    s = Settings.model_validate(cfg["settings"]).service
    cap = max(16, s.max_connections // max(1, s.api_workers))
    limits = ConnectionLimits(connection_cap(cap, raise_open_file_limit()), s.header_timeout_s, s.keep_alive_timeout_s,
                              s.body_timeout_s)
    protocol = guarded_protocol(limits)
    globals()["GuardedProtocol"] = protocol
    return protocol


def _exit_with_parent(parent: int) -> None:
    """uvicorn's workers outlive a killed manager; ours must not (the rig process is gone with it)."""
    def watch():
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        log.error("the rig serve process %s is gone; API worker %s exits", parent, os.getpid())
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def create_worker_app():
    """The app of one API worker (uvicorn calls it in the worker: ``factory=True``)."""
    from rig.api.app import create_app
    from rig.auth.token_guard import TokenGuard
    from rig.api.channel import RigChannel
    from rig.api.service import RigService
    from rig.api.supervisor import SupervisorView
    from rig.auth.token_record import TokenRecord

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = _worker_config()
    _exit_with_parent(int(cfg["parent_pid"]))
    settings = Settings.model_validate(cfg["settings"])
    params = RigParams.model_validate(cfg["params"])
    channel_dir = Path(cfg["channel_dir"])
    guard = TokenGuard.attach(TokenRecord.in_dir(channel_dir))
    service = RigService(settings, params, RigChannel(channel_dir), supervisor=SupervisorView(channel_dir))
    atexit.register(service.close)
    return create_app(service, guard)


def serve_workers(settings: Settings, params: RigParams, supervisor, overlay: dict | None, model_file: str | None) -> int:
    """The main process of ``rig serve`` with N > 1 workers: the rig process, then uvicorn's manager."""
    from uvicorn.config import STARTUP_FAILURE
    from uvicorn.supervisors import Multiprocess

    from rig.api.connections import server_config
    from rig.protocol import wire
    from rig.api.channel import RigChannel
    from rig.sweep.plc_driver import PlcDriver

    s = settings.service
    supervisor.start()
    try:
        if overlay is not None:  # the file's values become the active model version
            vid = RigChannel(supervisor.channel_dir).call(wire.AdoptModelFile(
                overlay=overlay, label=f"file {Path(model_file or '').name}", by="rig serve --model"))["id"]
            print(f"model version {vid} ({model_file}) is active", flush=True)
        os.environ[ENV] = json.dumps({
            "settings": settings.model_dump(mode="json", exclude={"service": {"api_token"}}),
            "params": params.model_dump(mode="json"),
            "channel_dir": str(supervisor.channel_dir),
            "parent_pid": os.getpid(),
        })
        config = server_config("rig.api.worker:create_worker_app", s.host, s.port, s,
                               factory=True, workers=s.api_workers,
                               # an open SSE stream never ends by itself: a worker stops after this
                               timeout_graceful_shutdown=GRACEFUL_S)
        config.http = PROTOCOL  # the class server_config built here cannot be pickled to a worker
        sock = config.bind_socket()
        print(f"rig service on http://{s.host}:{s.port}/  (PLC {PlcDriver(settings.plc).address}, database {s.database}, "
              f"rig process {supervisor.pid}, {s.api_workers} API workers)", flush=True)
        manager = Multiprocess(config, sockets=[sock])
        manager.run()  # until SIGTERM or SIGINT; restarts a worker that dies
        sock.close()
    finally:
        supervisor.stop()  # outputs to 0 V, store closed, channel directory (and token record) removed
    if any(p.exitcode == STARTUP_FAILURE for p in manager.processes):
        log.error("an API worker could not start (its log above says why); rig serve stopped")
        return STARTUP_FAILURE
    return 0
