"""Service settings: the ``[plc]``, ``[service]`` and ``[sweep]`` tables of config/rig.toml.

Physical parameters are rig.model.params' job; this module holds the rest.
Every bad value raises ConfigError naming the file, the key, the value and
what is allowed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from rig.errors import ConfigError
from rig.model.params import find_config, load_config


class PlcSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    host: str = Field("127.0.0.1", min_length=1)
    port: int = Field(102, ge=1, le=65535)
    rack: int = Field(0, ge=0, le=7)
    slot: int = Field(2, ge=0, le=31)
    # How long the e-stop write may wait for the PLC's acknowledgement on one link before the client
    # gives it up (tries the other link, then stops the heartbeat: the watchdog zeroes the outputs).
    estop_budget_s: float = Field(0.040, gt=0, le=2.0,
                                  description="a CPU 314 acknowledges a write in a few ms; 40 ms by default")


class ServiceSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    host: str = Field("127.0.0.1", min_length=1, description="bind address; 127.0.0.1 unless told otherwise")
    port: int = Field(8000, ge=1, le=65535)
    # the e-stop's own listener in the rig process (rig.sweep.estop_http), on the same host
    estop_port: int = Field(8001, ge=0, le=65535,
                            description="port of POST /estop in the rig process (bearer token); 0 = a free port")
    database: str = Field("var/rig.db", min_length=1)
    export_dir: str = Field("var/exports", min_length=1, description="where the VIBXPERT writes its exports")
    export_root: str = Field("var/sweeps", min_length=1, description="the only folder sweep import/export may use")
    api_token: str = Field("", description="bearer token; RIG_API_TOKEN overrides it")
    token_lifetime_s: float = Field(0.0, ge=0, le=366 * 86400,
                                    description="a token is refused this long after it was issued (start or rotation); 0 = never")
    max_body_bytes: int = Field(65536, ge=1024, le=10_000_000)
    # rig serve: API worker processes (rig.api.worker); 1 = the API in rig serve's own process
    api_workers: int = Field(1, ge=1, le=32, description="uvicorn worker processes serving the API (1 = in rig serve's process)")
    # who may call (rig.api.guards): Host names besides the bound address (never localhost by default: rig.auth.origins)
    allowed_hosts: list[Annotated[str, Field(min_length=1, max_length=260)]] = Field(
        default_factory=list, max_length=100,
        description="extra names the service answers to, as 'name' (at the service's port) or 'name:port'")
    # what one client can hold (rig.api.connections)
    max_connections: int = Field(1024, ge=16, le=1_000_000, description="open HTTP connections at most")
    header_timeout_s: float = Field(10.0, gt=0, le=300, description="a request head must arrive within this")
    keep_alive_timeout_s: float = Field(5.0, ge=1, le=300, description="an idle keep-alive connection is closed after this")
    body_timeout_s: float = Field(30.0, gt=0, le=3600, description="a request body must arrive within this")
    max_header_bytes: int = Field(16384, ge=4096, le=1_048_576, description="request line + headers at most")

    @field_validator("allowed_hosts")
    @classmethod
    def _hosts(cls, values: list[str]) -> list[str]:
        from rig.auth.origins import host_port

        for v in values:
            if host_port(v, 80) is None:
                raise ValueError(f"{v!r} is no host name or host:port")
        return values

    @model_validator(mode="after")
    def _two_ports(self) -> "ServiceSettings":
        if self.estop_port == self.port:
            raise ValueError(f"estop_port {self.estop_port} is the API's port too; the e-stop listener needs a port of its own")
        return self


class SweepSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    export_timeout_s: float = Field(30.0, gt=0, le=3600)
    run_timeout_factor: float = Field(3.0, ge=1, le=100)
    run_timeout_margin_s: float = Field(20.0, ge=0, le=3600)
    on_point_failure: Literal["continue", "stop"] = "continue"
    recover_timeout_s: float = Field(30.0, ge=0, le=3600, description="after a failed point, wait this long for the PLC link and RUN mode")
    lease_s: float = Field(1.5, gt=0, le=60, description="the PLC heartbeat stops when the sweep's loop has not shown life for this long (rig.sweep.lease)")
    presence_timeout_s: float = Field(1.0, ge=0.3, le=5.0, description="an attended sweep e-stops when no valid operator "
                                      "presence message came for this long (rig.sweep.presence)")
    emulated_chain: bool = Field(False, description="the PLC is this package's emulator, whose e-stop chain is software: "
                                 "an unattended sweep needs no commissioning record. Set by rig demo and the tests; "
                                 "refused in a config file")
    step_timeout_s: float = Field(60.0, gt=0, le=3600, description="a step of the sweep thread between the PLC's waits "
                                  "(a run's record stored, its harmonics, the metrics, a target's correction) at most; "
                                  "the sweep thread shows life while it waits for one, and a longer one fails the sweep")


TOKEN_ENV = "RIG_API_TOKEN"
TOKEN_FILE_MAX_BYTES = 4096  # a token is 8 to 200 characters; a larger file is the wrong file


def read_token_file(path: str | os.PathLike[str], option: str = "--token-file") -> str:
    """The token in file ``path`` (one line; the newline after it is not part of it).

    A token on the command line is readable by every local user (``ps``, /proc/PID/cmdline); a
    file is not, unless its mode lets others read it: such a file is refused, naming it and its
    mode. The mode is checked on the file opened, not on the name (no swap between the two)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOCTTY", 0))
    except OSError as err:
        raise ConfigError(f"{option} {path}: cannot open the token file: {err.strerror}") from None
    try:
        st = os.fstat(fd)
        mode = st.st_mode & 0o7777
        if not (st.st_mode & 0o170000) == 0o100000:  # S_IFREG
            raise ConfigError(f"{option} {path}: the token file is not a regular file")
        if mode & 0o077:
            raise ConfigError(f"{option} {path}: the token file has mode {mode:04o}, so other users can read or "
                              f"change it; it must be private to its owner (chmod 600 {path})")
        data = os.read(fd, TOKEN_FILE_MAX_BYTES + 1)
    finally:
        os.close(fd)
    if len(data) > TOKEN_FILE_MAX_BYTES:
        raise ConfigError(f"{option} {path}: the token file is over {TOKEN_FILE_MAX_BYTES} bytes; it holds one token")
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise ConfigError(f"{option} {path}: the token file is not ASCII text") from None
    token = text[:-1] if text.endswith("\n") else text
    token = token[:-1] if token.endswith("\r") else token
    if not token:
        raise ConfigError(f"{option} {path}: the token file is empty")
    return token  # TokenGuard checks what a token may be


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    plc: PlcSettings = PlcSettings()
    service: ServiceSettings = ServiceSettings()
    sweep: SweepSettings = SweepSettings()
    source: str = "defaults"

    def token(self) -> str:
        return os.environ.get(TOKEN_ENV) or self.service.api_token

    def take_token(self, token_file: str | None = None) -> str:
        """The token: from ``token_file`` if given (``read_token_file``), else as ``token()``; and
        ``RIG_API_TOKEN`` removed from this process's environment, so that no process started from
        here (the rig process, the API workers, a diagnosis) inherits it: the token is in no
        environment."""
        token = read_token_file(token_file) if token_file is not None else self.token()
        os.environ.pop(TOKEN_ENV, None)
        return token


def load_settings(path: str | Path | None = None) -> Settings:
    found = find_config(path)
    path = found if found is not None else "built-in defaults"
    cfg = load_config(found)
    values = {k: cfg[k] for k in ("plc", "service", "sweep") if k in cfg}
    if "emulated_chain" in values.get("sweep", {}):
        raise ConfigError(f"{path}: [sweep] emulated_chain may not be set in a config file: it tells the rig process "
                          "that its PLC is the emulator, so that a sweep may run unattended without a proven e-stop "
                          "chain; rig demo sets it for its own emulated rig")
    try:
        return Settings(**values, source=str(path))
    except ValidationError as err:
        msgs = []
        for e in err.errors():
            loc = ".".join(str(p) for p in e["loc"])
            msgs.append(f"{path}: [{loc.rsplit('.', 1)[0]}] {loc.rsplit('.', 1)[-1]} = {e.get('input')!r}: {e['msg']}")
        raise ConfigError("\n".join(msgs)) from None


def with_overrides(settings: Settings, section: str, values: dict, names: dict[str, str] | None = None) -> Settings:
    """``settings`` with keys of ``[section]`` replaced (a None value keeps the key), validated.

    ``model_copy(update=...)`` does not validate; command-line overrides come through
    here so that ``--port 70000`` is refused as clearly as ``port = 70000`` in the file.
    ``names`` maps a key to what the user typed (e.g. ``{"port": "--port"}``) for the message.
    """
    current = getattr(settings, section)
    merged = {**current.model_dump(), **{k: v for k, v in values.items() if v is not None}}
    try:
        new = type(current).model_validate(merged)
    except ValidationError as err:
        msgs = []
        for e in err.errors():
            key = ".".join(str(p) for p in e["loc"])
            where = (names or {}).get(key, f"[{section}] {key}")
            msgs.append(f"{where} {e.get('input')!r}: {e['msg']}")
        raise ConfigError("; ".join(msgs)) from None
    return settings.model_copy(update={section: new})
