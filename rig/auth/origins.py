"""The names this service answers to: the allow-list behind the Host and Origin checks (rig.api.guards).

Plain functions on strings, without the web framework, so that rig.settings can validate
``[service] allowed_hosts`` with the same parser the guard uses, and the rig process's e-stop
listener (rig.sweep.estop_http) checks an Origin as the API does without importing the API.
"""

from __future__ import annotations

import socket
from urllib.parse import urlsplit


def host_port(netloc: str, default_port: int) -> str | None:
    """'Name:port' in lower case, the port filled in; None for something that is no host[:port]."""
    netloc = netloc.strip().lower()
    if not netloc or any(c in netloc for c in "/@?#\\ ") or not netloc.isascii():
        return None
    if netloc.startswith("["):  # [v6] or [v6]:port
        host, sep, rest = netloc.partition("]")
        host += "]"
        if not sep or (rest and not rest.startswith(":")):
            return None
        port = rest[1:] if rest else ""
    else:
        host, _, port = netloc.partition(":") if netloc.count(":") == 1 else (netloc, "", "")
        if ":" in host:
            return None
    if not host or (port and not (port.isascii() and port.isdigit() and len(port) <= 5 and 0 < int(port) < 65536)):
        return None
    return f"{host}:{int(port) if port else default_port}"


def allowed_hosts(service) -> frozenset[str]:
    """The ``host:port`` values a Host header (and, with a scheme, an Origin) may name.

    Only addresses this service itself listens on at its port: the bound address (for a wildcard
    bind, the loopback address(es) it covers and the machine's name), plus ``[service]
    allowed_hosts`` (``name`` means ``name`` at the service's port).

    Not ``localhost``, nor ``[::1]`` unless bound: Chromium resolves ``localhost`` to
    ``[::1]`` first, where a service bound to 127.0.0.1 does not listen and any local user may. A
    page served there (a fake dashboard, or a fake e-stop listener answering 200) was accepted as
    the dashboard's origin, could call the API with it, and received the token. The numeric
    address this service holds cannot be taken by anyone else while it runs."""
    port = service.port
    names: set[str] = set()
    if service.host in ("0.0.0.0", ""):
        names |= {"127.0.0.1", socket.gethostname()}
    elif service.host == "::":  # Linux's default: a dual-stack socket, 127.0.0.1 included
        names |= {"127.0.0.1", "[::1]", socket.gethostname()}
    else:
        names.add(f"[{service.host}]" if ":" in service.host and not service.host.startswith("[") else service.host)
    out = {f"{n.lower()}:{port}" for n in names}
    for entry in service.allowed_hosts:
        hp = host_port(entry, port)
        if hp is not None:
            out.add(hp)
    return frozenset(out)


def origin_malformed(origin: str) -> str | None:
    """Why an ``Origin`` header is no URL at all (``http://[`` made urlsplit raise and killed the
    e-stop listener), or None. Such a header is refused with 400 wherever it is sent."""
    try:
        urlsplit(origin.strip())
    except ValueError as err:
        return f"the Origin header is not a URL ({err})"
    return None


def origin_allowed(origin: str, hosts: frozenset[str]) -> bool:
    """Whether a browser's ``Origin`` header names the dashboard itself ('null' and anything odd do not)."""
    try:
        parts = urlsplit(origin.strip())
    except ValueError:  # malformed: never the dashboard's (origin_malformed says why)
        return False
    if parts.scheme not in ("http", "https") or parts.path or parts.query or parts.fragment or parts.username:
        return False
    hp = host_port(parts.netloc, 443 if parts.scheme == "https" else 80)
    return hp is not None and hp in hosts
