"""``rig emulator``: run the emulated PLC + rig + VIBXPERT on its own.

The emulator is test equipment, not part of the service; it ships in the package
(``rig.sim``) so that ``rig emulator`` and ``rig demo`` work from an installed wheel.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from rig.errors import ConfigError, RigError
from rig.sim.operator import ACTIONS

def parse_effect(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` with a model parameter name or symbol (tau, g2, x_d, C_ip, ...)."""
    from rig.model.params import canonical_name

    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise ConfigError(f"--effect {text!r} must be NAME=VALUE, e.g. --effect tau=0.002")
    try:
        number = float(value)
    except ValueError:
        raise ConfigError(f"--effect {text!r}: {value.strip()!r} is not a number") from None
    return canonical_name(name), number


def check_port(port: int, option: str, allow_zero: bool = False) -> None:
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        raise ConfigError(f"{option} {port} must be {low}..65535" + (" (0: a free one)" if allow_zero else ""))


def check_seed(seed: int) -> None:
    if not 0 <= seed < 2**63:
        raise ConfigError(f"--seed {seed} must be a whole number from 0 to 2**63 - 1")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulator",
        help="run the emulated S7-300 PLC, rig and VIBXPERT",
        description="Serve the emulated CPU 314 (PDU 240, rack 0 slot 2) running the rig program; "
        "the emulated rig is the project's model with optional extensions; one VIBXPERT export per run.",
        epilog="The person at the rig types on stdin, one action a line: " + ", ".join(ACTIONS)
        + " (`help` says what each does).",
    )
    p.add_argument("--port", type=int, default=1102, help="TCP port (default 1102; a real CPU uses 102)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--export-dir", type=Path, default=None, help="folder for the VIBXPERT export files")
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                   help="switch on a model extension (spec §6 and docs/model.md), e.g. tau=0.002, g2=0.9, zeta=0.5, "
                   "tau_m=0.0015, k_L=1e6, m_L=50, p_T=5e5, tau_2=0.002 (repeatable)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="wall seconds per emulated second: 1 real time (default), 0 as fast as possible")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--config", help="config file whose [model] and [extensions] the emulated rig follows "
                                    "(default: config/rig.toml, as rig serve)")
    p.add_argument("--wiring", default="healthy", metavar="NAME",
                   help="an installation fault for `rig commission` to find: healthy (default), "
                        "swapped_channels, valve2_inverted, sensor_inverted, sensor_misscaled, db101_missing, "
                        "db100_wrong_size, other_version, other_pdu, dead_heartbeat")
    p.set_defaults(func=run)


def run(args) -> int:
    from rig.model.params import load_params
    from rig.sim.emulator import S7_SWITCH_INTERVAL_S, EmulatedPlc

    from rig.sim.wiring import FAULTS, HEALTHY

    effects = dict(parse_effect(e) for e in args.effect)
    if args.wiring != "healthy" and args.wiring not in FAULTS:
        raise ConfigError(f"--wiring {args.wiring!r} must be healthy or one of {', '.join(FAULTS)}")
    wiring = FAULTS.get(args.wiring, HEALTHY)
    if not (math.isfinite(args.time_scale) and args.time_scale >= 0):
        raise ConfigError(f"--time-scale {args.time_scale!r} must be 0 (as fast as possible) or a positive number")
    check_seed(args.seed)
    check_port(args.port, "--port")
    params = load_params(args.config)  # a bad file stops here, naming file and key
    from rig.ports import check_ports_free

    check_ports_free(args.host, [(args.port, "--port")])  # python-snap7 would listen beside another (SO_REUSEPORT)
    sys.setswitchinterval(S7_SWITCH_INTERVAL_S)  # this process is the emulated CPU alone (rig.sim.emulator)
    from rig.gcfreeze import freeze_startup_heap

    freeze_startup_heap()  # the watchdog's clock runs here: no full collector pass stalls the cycle thread
    emu = EmulatedPlc(
        port=args.port, host=args.host, export_dir=args.export_dir, effects=effects,
        time_scale=args.time_scale, seed=args.seed, wiring=wiring, params=params,
    )
    try:
        emu.start()
    except Exception as err:  # noqa: BLE001 - a busy port etc. becomes a one-line error
        raise ConfigError(f"cannot start the emulator on {args.host}:{args.port}: {err}") from err
    shown = ", ".join(f"{k}={v:g}" for k, v in effects.items()) or "none (baseline model)"
    print(f"rig emulator: CPU 314 on {args.host}:{emu.port} (rack 0, slot 2, PDU {emu.negotiated_pdu}); "
          f"time scale {args.time_scale:g}; effects: {shown}; wiring: {args.wiring}; exports: {args.export_dir or 'off'}",
          flush=True)
    from rig.sim.operator import start_reader

    if start_reader(emu) is not None:  # the person at the rig: `chain open`, `chain close`, ... (`help`)
        print("rig emulator: operator actions on stdin, one a line (`help` lists them)", flush=True)
    try:
        while emu.error is None:
            time.sleep(0.2)
        raise RigError(f"emulator cycle thread failed: {emu.error!r}")
    finally:
        emu.stop()
