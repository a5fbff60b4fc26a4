"""``rig serve``: the service against a PLC (``rig demo``, the emulated rig beside it, is in ``rig.sim.demo``)."""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from pathlib import Path

from rig.errors import ConfigError

log = logging.getLogger("rig.api")


def build_service(settings, params, driver=None, supervisor=None):
    """The service as ``rig serve`` runs it: the rig process (PLC client, heartbeat, e-stop, runner,
    writable store) started and supervised beside this API process, which reads the store and
    sends commands over the local channel. ``driver`` is not used here (the rig process makes its
    own from ``settings.plc``); it is accepted for the callers of the one-process layout.
    ``supervisor``: one made (not started) by the caller, e.g. to write the token record first."""
    from rig.api.channel import RigChannel
    from rig.api.service import RigService
    from rig.api.supervisor import RigSupervisor

    supervisor = (supervisor or RigSupervisor(settings, params)).start()
    try:
        return RigService(settings, params, RigChannel(supervisor.channel_dir), supervisor=supervisor)
    except BaseException:
        supervisor.stop()
        raise


def close_service(service) -> None:
    """Close the API side, then stop the rig process (outputs to 0 V, store closed)."""
    try:
        service.close()
    finally:
        if service.supervisor is not None:
            service.supervisor.stop()


def _retry_connect_in_background(driver) -> None:
    from rig.sweep.rig_process import retry_connect_in_background

    retry_connect_in_background(driver)


def _serve(app, host: str, port: int, on_started=None) -> None:
    from rig.api.connections import server_config
    from rig.api.server import RigServer

    # connection cap, request-head and keep-alive timeouts, the open-file limit raised (rig.api.connections)
    config = server_config(app, host, port, app.state.service_settings)
    # its stop ends the open event streams first (a dashboard left open held the stop: rig.api.server)
    server = RigServer(config, bus=app.state.service.bus)
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        # uvicorn shuts down gracefully on SIGTERM and then re-raises it with the handler it found.
        # With the default handler that kills the process before the caller's ``finally`` (service.close():
        # outputs to 0 V, store closed) runs; SystemExit lets it run.
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
    if on_started is not None:
        def wait_and_call():
            while not server.started:
                time.sleep(0.05)
            on_started()
        threading.Thread(target=wait_and_call, daemon=True).start()
    server.run()


SERVE_OPTIONS = {"host": "--host", "port": "--port", "database": "--db", "export_dir": "--export-dir",
                 "api_workers": "--workers", "estop_port": "--estop-port"}


def _settings(args):
    from rig.settings import load_settings, with_overrides

    settings = load_settings(args.config)
    settings = with_overrides(settings, "service", {
        "host": args.host, "port": args.port, "database": args.db, "export_dir": args.export_dir,
        "api_workers": getattr(args, "workers", None), "estop_port": getattr(args, "estop_port", None),
    }, SERVE_OPTIONS)
    if args.plc:
        host, _, port = args.plc.rpartition(":")
        if not host or not (port.isascii() and port.isdigit()):
            raise ConfigError(f"--plc {args.plc!r} must be HOST:PORT")
        settings = with_overrides(settings, "plc", {"host": host, "port": int(port)},
                                  {"host": f"--plc {args.plc!r}: host", "port": f"--plc {args.plc!r}: port"})
    return settings


def cmd_serve(args) -> int:
    from rig.api.app import create_app
    from rig.auth.token_guard import TokenGuard
    from rig.model.params import load_params
    from rig.sweep.plc_driver import PlcDriver
    from rig.api.supervisor import RigSupervisor
    from rig.auth.token_record import TokenRecord

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings = _settings(args)
    # read, and out of the environment before any process is started
    token = settings.take_token(getattr(args, "token_file", None))
    if not token:
        raise ConfigError("no API token: give --token-file PATH, or set RIG_API_TOKEN or [service] api_token in the config; "
                          "the service refuses to run unguarded")
    TokenGuard(token, settings.service.token_lifetime_s)  # a bad token stops here, before anything starts
    params = load_params(args.config)
    for d in (Path(settings.service.database).parent, Path(settings.service.export_dir)):
        d.mkdir(parents=True, exist_ok=True)
    overlay = None
    if args.model:  # read before anything starts: a bad file stops here, naming file and key
        from rig.model.overlay import load_overlay

        _, overlay = load_overlay(params, args.model)
    s = settings.service
    from rig.ports import check_ports_free

    # a taken port is one line naming what chose it, before the rig process starts
    estop_from = "--estop-port" if getattr(args, "estop_port", None) is not None else "[service] estop_port"
    check_ports_free(s.host, [(s.port, "--port"), (s.estop_port, estop_from)])
    from rig.store.writer_lock import check_free

    check_free(s.database)  # another service on this database: one line with its pid, before anything starts
    supervisor = RigSupervisor(settings, params)
    # one token record for every API worker and the rig process's e-stop listener (rig.auth.token_record)
    guard = TokenGuard(token, s.token_lifetime_s, shared=TokenRecord.in_dir(supervisor.channel_dir))
    if s.api_workers > 1:
        from rig.api.worker import serve_workers

        return serve_workers(settings, params, supervisor, overlay, args.model)
    service = build_service(settings, params, supervisor=supervisor)
    if overlay is not None:  # the file's values become the active model version
        try:
            vid = service.models.adopt_overlay(overlay, f"file {Path(args.model).name}", "rig serve --model")
        except BaseException:
            close_service(service)
            raise
        print(f"model version {vid} ({args.model}) is active", flush=True)
    app = create_app(service, guard)
    print(f"rig service on http://{s.host}:{s.port}/  (PLC {PlcDriver(settings.plc).address}, database {s.database}, "
          f"rig process {service.supervisor.pid})", flush=True)
    try:
        _serve(app, s.host, s.port)
    finally:
        close_service(service)
    return 0


def register(sub) -> None:
    p = sub.add_parser("serve", help="run the sweep service (REST API and dashboard)")
    p.add_argument("--config", help="config file (default: config/rig.toml)")
    p.add_argument("--host", help="bind address (default from config: 127.0.0.1)")
    p.add_argument("--port", type=int)
    p.add_argument("--estop-port", type=int, metavar="PORT",
                   help="the e-stop listener's port (default from config: [service] estop_port = 8001)")
    p.add_argument("--db", help="SQLite database file")
    p.add_argument("--export-dir", help="the VIBXPERT export folder")
    p.add_argument("--plc", metavar="HOST:PORT", help="PLC address (default from config)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="API worker processes (default from config: [service] api_workers = 1, the API in this process)")
    p.add_argument("--model", metavar="FILE.toml", help="a model overlay (rig diagnose --save-model) to make the active version")
    p.add_argument("--token-file", metavar="PATH",
                   help="read the API token from this file (mode 0600 or stricter); before RIG_API_TOKEN and [service] api_token")
    p.set_defaults(func=cmd_serve)
