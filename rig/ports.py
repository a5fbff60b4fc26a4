"""Is a TCP port free to listen on? Asked before anything starts, so that a taken port is
one line naming the option that chose it, and no emulator, rig process or server is left behind.

A trial bind without ``SO_REUSEPORT`` fails while anything listens there, also a listener that set
``SO_REUSEPORT`` itself (python-snap7's server does, and a second emulator on the same port would
otherwise listen beside the first and answer half of the connections). ``SO_REUSEADDR`` keeps a
port whose last connections are in TIME_WAIT from counting as taken.
"""

from __future__ import annotations

import errno
import socket

from rig.errors import ConfigError


def port_in_use(host: str, port: int) -> bool:
    """True if something listens on ``host:port``; port 0 (a free one) is never in use. Another
    reason the port cannot be bound (no permission for a port below 1024, an address not on this
    machine) is raised as the OSError it is."""
    if port == 0:
        return False
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as err:
            if err.errno == errno.EADDRINUSE:
                return True
            raise
    return False


def check_ports_free(host: str, ports: list[tuple[int, str]]) -> None:
    """``ports``: (port, the option or setting that chose it). ConfigError for the first one taken."""
    for port, option in ports:
        try:
            taken = port_in_use(host, port)
        except OSError as err:
            raise ConfigError(f"{option} {port}: cannot listen on {host}:{port}: {err.strerror or err}") from None
        if taken:
            raise ConfigError(f"{option} {port}: {host}:{port} is already in use (another rig demo, rig serve or "
                              f"emulator?); stop it or choose another port with {option}")
