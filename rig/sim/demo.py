"""``rig demo``, the main job: the emulated PLC + rig + VIBXPERT and the service beside it.

It lives with the emulator so that it travels with the installed package; ``rig.api``,
``rig.sweep`` and ``rig.plc`` never import ``rig.sim`` (tests/integration/test_import_contract.py).
"""

from __future__ import annotations

import logging
import os
import secrets
import sys
from pathlib import Path

from rig.errors import ConfigError

DEMO_FREQUENCIES = [5.0 * k for k in range(1, 11)]
DEMO_COMMANDS = [20.0, 40.0, 60.0, 80.0, 100.0]


def demo_token(args) -> str:
    """The demo's API token: ``--token-file``, else ``--token`` (``cmd_demo`` warns that a command
    line is readable by every local user), else ``RIG_API_TOKEN``, else a random one. ``RIG_API_TOKEN`` is
    taken out of the environment, so the rig process started from here does not inherit it."""
    from rig.settings import TOKEN_ENV, read_token_file

    from_env = os.environ.pop(TOKEN_ENV, None)
    if args.token is not None and args.token_file is not None:
        raise ConfigError("give --token or --token-file, not both")
    if args.token_file is not None:
        return read_token_file(args.token_file)
    if args.token is not None:
        return args.token
    return from_env or secrets.token_urlsafe(18)


TOKEN_ON_COMMAND_LINE = ("rig demo: warning: --token puts the token on the command line, which every local user can "
                         "read (ps, /proc/PID/cmdline); use --token-file PATH (mode 0600) or RIG_API_TOKEN instead")


def cmd_demo(args) -> int:
    from rig.api.app import create_app
    from rig.auth.token_guard import TokenGuard
    from rig.model.params import load_params
    from rig.ports import check_ports_free
    from rig.api.cli import _serve, build_service, close_service
    from rig.sim.cli import check_port, check_seed, parse_effect
    from rig.sim.emulator import EmulatedPlc
    from rig.settings import load_settings, with_overrides
    from rig.protocol.request import SweepRequest

    # Every argument is checked before anything starts, so a bad one is a one-line error
    # and leaves no emulator or server behind.
    data = Path(args.data)
    effects = dict(parse_effect(e) for e in args.effect)
    check_port(args.plc_port, "--plc-port", allow_zero=True)
    check_seed(args.seed)
    base = load_settings(args.config)
    settings = with_overrides(base, "service", {
        "host": args.host, "port": args.port, "estop_port": args.estop_port, "database": str(data / "demo.db"),
        "export_dir": str(data / "exports"), "export_root": str(data / "sweeps"),
    }, {"host": "--host", "port": "--port", "estop_port": "--estop-port", "database": "--data",
        "export_dir": "--data", "export_root": "--data"})
    params = load_params(args.config)
    token = demo_token(args)
    guard = TokenGuard(token, settings.service.token_lifetime_s)  # ConfigError for a short token
    if args.token is not None:  # after the token's own check: a refused token is one line, not two
        print(TOKEN_ON_COMMAND_LINE, file=sys.stderr, flush=True)
    # a taken port is one line naming its option, before the emulator or the rig process starts
    # (uvicorn's own "address already in use" came after both, among INFO lines, with exit 3)
    check_ports_free(settings.service.host, [(settings.service.port, "--port"),
                                             (settings.service.estop_port, "--estop-port"),
                                             (args.plc_port, "--plc-port")])
    from rig.store.writer_lock import check_free

    check_free(settings.service.database)  # a demo (or rig serve) already on this database: its pid, exit 2

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    exports = data / "exports"
    exports.mkdir(parents=True, exist_ok=True)
    # the emulated rig is the configured one: the model beside it and the rig it stands for
    # share the config's [model] and [extensions] (before, the emulator took the built-in
    # defaults whatever --config said, and every point showed the difference as a model error)
    emulator = EmulatedPlc(port=args.plc_port, export_dir=exports, effects=effects,
                           time_scale=0.0 if args.fast else 1.0, seed=args.seed, params=params)
    try:
        emulator.start()
    except Exception as err:
        raise ConfigError(f"cannot start the emulated PLC on 127.0.0.1:{args.plc_port}: {err}") from err
    service = None
    try:
        settings = with_overrides(settings, "plc", {"host": "127.0.0.1", "port": emulator.port})
        # the emulated rig's e-stop chain is software: its own sweep may run unattended
        settings = with_overrides(settings, "sweep", {"emulated_chain": True})
        service = build_service(settings, params)  # the rig process beside this one (rig.api.supervisor)
        app = create_app(service, guard)
        url = f"http://{args.host}:{args.port}/"

        def started():
            print(f"\nEHES rig demo: emulated PLC on 127.0.0.1:{emulator.port} "
                  f"({'as fast as possible' if args.fast else 'real time'}), database {data / 'demo.db'}", flush=True)
            print(f"  dashboard:  {url}", flush=True)
            print(f"  API token:  {token}", flush=True)
            if service.supervisor is not None and service.supervisor.estop_port:
                print(f"  e-stop:     POST http://{args.host}:{service.supervisor.estop_port}/estop with the token "
                      "(or POST /api/estop without it)", flush=True)
            if effects:
                print(f"  hidden effect in the emulated rig: {effects}", flush=True)
            if not args.fast:
                req = SweepRequest(frequencies_hz=DEMO_FREQUENCIES, commands_pct=DEMO_COMMANDS, periods=8, label="paper grid (demo)",
                                   unattended=True)
                sid = service.start_sweep(req)
                print(f"  started the paper sweep {sid}: {len(DEMO_FREQUENCIES) * len(DEMO_COMMANDS)} points, live on the dashboard", flush=True)
            print("  Ctrl-C stops the demo.", flush=True)

        _serve(app, args.host, args.port, on_started=started)
    finally:
        if service is not None:
            close_service(service)
        emulator.stop()
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="emulated rig + service + dashboard; starts the paper sweep at real time")
    p.add_argument("--fast", action="store_true", help="emulator as fast as possible, and no sweep started")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--estop-port", type=int, help="port of the e-stop listener (default from config: 8001)")
    p.add_argument("--plc-port", type=int, default=0, help="emulated PLC port (default: a free one)")
    p.add_argument("--token", help="API token (readable by every local user on the command line: prefer --token-file "
                                   "or RIG_API_TOKEN; default: a random one, printed)")
    p.add_argument("--token-file", metavar="PATH", help="read the API token from this file (mode 0600 or stricter)")
    p.add_argument("--data", default="var/demo", help="folder for the database and the exports")
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE", help="hidden effect in the emulated rig")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config")
    p.set_defaults(func=cmd_demo)
