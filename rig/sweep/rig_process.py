"""The rig process: the safety path on its own.

It owns the PLC client (heartbeat thread, e-stop), the sweep runner and the writable store, and
serves no HTTP: the API process(es) read the store and send commands over the local channel
(rig.sweep.channel, rig.protocol.channel), the e-stop over a socket and a thread of its own.

``python -m rig.sweep.rig_process`` is started by the API process (rig.api.supervisor): its
first stdin line is the configuration (``{"settings", "params", "channel_dir"}``), and it
holds the store's writer lock for as long as it runs (rig.store.writer_lock: one service per
database; a second is answered ``{"ready": false, "error": ...}``), and it
answers ``ready`` on stdout once the store is open (interrupted sweeps marked) and both
sockets listen. Its stdin stays open for as long as the API process lives: at end of file (the
API process is gone, even by SIGKILL) the rig process exits at once without a word to the PLC,
so its heartbeat stops and the PLC's watchdog zeroes the outputs within 500 ms. SIGTERM and
SIGINT stop it cleanly: outputs to 0 V (STOP, or the e-stop path), store closed.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

from rig.model.params import RigParams
from rig.settings import Settings
from rig.auth.origins import allowed_hosts
from rig.protocol import wire
from rig.protocol.channel import COMMANDS, ESTOP
from rig.sweep.channel import CommandServer, EstopServer
from rig.sweep.core import RigCore
from rig.sweep.estop_http import EstopListener
from rig.auth.token_record import TokenRecord

log = logging.getLogger("rig.rig_process")

# The heartbeat thread shares the interpreter lock with the runner and the channel's threads
# (no HTTP any more); a short switch interval lets it in sooner.
SWITCH_INTERVAL_S = 0.001
EXIT_API_GONE = 70


def connect_or_retry(driver) -> None:
    """Connect the driver; when the PLC is not reachable, keep trying in the background (reading only)."""
    try:
        driver.connect()
    except Exception as err:  # the rig process still starts; health shows why and the client keeps trying
        log.error("PLC at %s not reachable at start-up: %s", driver.address, err)
        retry_connect_in_background(driver)


def retry_connect_in_background(driver) -> None:
    def loop():
        delay = 0.5
        while not driver.client.connected:
            time.sleep(delay)
            try:
                driver.connect()
                log.info("PLC at %s connected", driver.address)
                return
            except Exception as err:
                driver.last_error = str(err)
                delay = min(delay * 2, 10.0)

    threading.Thread(target=loop, name="plc-connect", daemon=True).start()


def build_rig(settings: Settings, params: RigParams, driver) -> RigCore:
    sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
    connect_or_retry(driver)
    return RigCore(settings, params, driver)


class RigEndpoints:
    """The sockets of a rig core: commands (a bounded pool of threads), the API's e-stop (a thread of its
    own) and the e-stop's HTTP listener (rig.sweep.estop_http, a thread of its own)."""

    def __init__(self, core: RigCore, channel_dir: str | os.PathLike, estop_auth: dict | None = None,
                 estop_sock: socket.socket | None = None):
        d = Path(channel_dir)
        self.core = core
        s = core.settings.service
        self.listener = EstopListener(s.host, s.estop_port, core.estop_now, core.estop_after, allowed_hosts(s),
                                      inherited=estop_sock, presence=core.runner.presence.message)
        core.presence_path = self._presence_path
        # the service's token record (rig serve: shared with every API worker), when there is one
        self.listener.auth.record = TokenRecord.in_dir(d)
        if estop_auth is not None:
            self.listener.auth.set(wire.EstopAuth.model_validate(estop_auth))
        self.listener.start()
        self.estop = EstopServer(d / ESTOP, core.estop_now, core.estop_after).start()
        self.commands = CommandServer(d / COMMANDS, self.handle).start()

    def _presence_path(self) -> str | None:
        """Why an operator's presence cannot reach this rig process now, or None."""
        if self.listener.port is None or self.listener.error is not None:
            return f"the e-stop listener is not serving ({self.listener.error or 'not bound yet'})"
        return None

    def handle(self, command) -> object:
        if isinstance(command, wire.EstopAuth):  # the API's token, as its hash (start, rotation)
            self.listener.auth.set(command)
            return {"estop_auth": True}
        result = self.core.handle(command)
        if isinstance(result, wire.RigStatus):
            result = result.model_copy(update={"estop_listener": self.listener.info()})
        return result

    def close(self) -> None:
        self.listener.close()
        self.commands.close()
        self.estop.close()


def _exit_when_stdin_closes(stopping: threading.Event) -> None:
    """The API process holds our stdin: end of file means it is gone. Exit at once, without a
    word to the PLC: the heartbeat stops with us and the watchdog zeroes the outputs."""
    try:  # the raw descriptor, not sys.stdin: a daemon thread inside the buffered reader's lock aborts the interpreter's exit
        while os.read(0, 4096):
            pass
    except OSError:
        pass
    if not stopping.is_set():
        log.error("the API process is gone; the rig process exits, the PLC watchdog zeroes the outputs")
        os._exit(EXIT_API_GONE)


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    line = sys.stdin.buffer.readline()
    if not line:
        log.error("no configuration on stdin; the rig process is started by `rig serve`")
        return 2
    cfg = json.loads(line)
    settings = Settings.model_validate(cfg["settings"])
    params = RigParams.model_validate(cfg["params"])
    from rig.store.writer_lock import EXITING_HOLDER_WAIT_S, StoreInUse, WriterLock

    # this process owns the writable store: one service per database, before the PLC is touched
    writer = WriterLock(settings.service.database)
    try:
        writer.acquire(EXITING_HOLDER_WAIT_S)
    except StoreInUse as err:
        log.error("%s", err)
        sys.stdout.write(json.dumps({"ready": False, "error": str(err)}) + "\n")
        sys.stdout.flush()
        return 2
    stopping = threading.Event()
    stopped_by: list[int] = []  # the first signal that stopped us

    def on_signal(signum, _frame):
        if not stopped_by:
            stopped_by.append(signum)
        stopping.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    threading.Thread(target=_exit_when_stdin_closes, args=(stopping,), name="api-watch", daemon=True).start()

    from rig.gcfreeze import freeze_startup_heap
    from rig.sweep.plc_driver import PlcDriver

    driver = PlcDriver(settings.plc)
    frozen = freeze_startup_heap()  # before the heartbeat starts: no full pass of the collector stalls it
    log.info("start-up heap frozen: %d objects outside the collector's passes", frozen)
    core = build_rig(settings, params, driver)
    endpoints = None
    try:
        # the e-stop port as rig serve's supervisor holds it (it outlives this process)
        fd = cfg.get("estop_fd")
        estop_sock = socket.socket(fileno=fd) if isinstance(fd, int) else None
        endpoints = RigEndpoints(core, cfg["channel_dir"], cfg.get("estop_auth"), estop_sock)
        sys.stdout.write(json.dumps({"ready": True, "pid": os.getpid(), "estop_port": endpoints.listener.port}) + "\n")
        sys.stdout.flush()
        log.info("rig process %s: PLC %s, database %s", os.getpid(), driver.address, settings.service.database)
        while not stopping.wait(0.5):
            pass
        log.info("rig process stopping")
    finally:
        stopping.set()
        t0 = time.monotonic()
        if endpoints is not None:
            endpoints.close()
        log.info("rig process: channels closed after %.2f s", time.monotonic() - t0)
        core.close(stop_reason(stopped_by[0] if stopped_by else None))
        log.info("rig process: core closed after %.2f s", time.monotonic() - t0)
        driver.close()
        writer.release()
        log.info("rig process stopped: outputs at 0 V, store closed (%.2f s)", time.monotonic() - t0)
    return stopped_exit_code(stopped_by[0]) if stopped_by else 0


def _release_multiprocessing_resources() -> None:
    """What the interpreter's exit would do for multiprocessing and ``os._exit`` skips: the
    finalizers that unlink the closed pools' semaphores. Without it the resource tracker warned
    of "leaked semaphore objects" at every stop."""
    import gc
    from multiprocessing import util

    gc.collect()
    run = getattr(util, "_run_finalizers", None)
    if run is not None:
        try:
            run(0)  # finalizers of exit priority >= 0: SemLock's unlink; not the ones that join processes
        except Exception:  # noqa: BLE001 - the stop is done; a warning at worst
            pass


def stop_reason(signum: int | None) -> str:
    """What an interrupted sweep's record says stopped it."""
    if signum == signal.SIGINT:
        return "the service was stopped (SIGINT, Ctrl-C) while the sweep ran"
    if signum == signal.SIGTERM:
        return "the service was stopped (SIGTERM) while the sweep ran"
    return "the service was stopped while the sweep ran"


def stopped_exit_code(signum: int) -> int:
    """128 + the signal, as a shell reports a process its signal ended: the supervisor tells a stop
    it asked for, or that came to the whole process group (Ctrl-C), from a crash."""
    return 128 + int(signum)


if __name__ == "__main__":
    code = main()
    # Everything that matters is done (outputs at 0 V, store closed); skip the interpreter's
    # teardown, which waited seconds for the pools' threads. The workers exit with their parent.
    logging.shutdown()
    sys.stdout.flush()
    _release_multiprocessing_resources()
    os._exit(code)
