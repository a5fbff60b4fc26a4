"""The API process starts the rig process and keeps it running (rig.sweep.rig_process).

``RigSupervisor.start()`` spawns ``python -m rig.sweep.rig_process``, hands it the configuration
on its stdin (which then stays open: the rig process exits when it closes, so it never outlives
the API process) and waits for its ``ready`` line. A watcher thread restarts it when it dies
(SIGKILL, OOM, a crash): the PLC's watchdog has zeroed the outputs by then, and the new rig
process marks the sweep that was running ``interrupted``. ``stop()`` ends it cleanly (SIGTERM:
outputs to 0 V, store closed).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable

from rig.errors import RigError
from rig.model.params import RigParams
from rig.settings import Settings
from rig.api.channel import remove_stale_socket_dirs, socket_dir

log = logging.getLogger("rig.supervisor")

READY_TIMEOUT_S = 120.0  # numba-free start-up, but the store's integrity and a busy machine
RESTART_DELAY_S = 0.5
RESTART_MAX_DELAY_S = 10.0  # a rig process that cannot start is retried at most this often
STOP_TIMEOUT_S = 20.0
SUPERVISOR_FILE = "supervisor.json"  # info() for API workers in other processes (SupervisorView)
# the rig process's exit codes after a clean stop by SIGINT or SIGTERM (rig_process.stopped_exit_code),
# and how long the watcher waits for this process's own stop before it takes such an exit for a crash
SIGNAL_STOP_CODES = (128 + 2, 128 + 15)
SIGNAL_STOP_GRACE_S = 5.0


class RigProcessFailed(RigError):
    """The rig process did not come up."""


class RigSupervisor:
    def __init__(self, settings: Settings, params: RigParams, ready_timeout_s: float = READY_TIMEOUT_S):
        self.settings = settings
        self.params = params
        self.ready_timeout_s = ready_timeout_s
        remove_stale_socket_dirs()  # those of services SIGKILLed before (their token records included)
        self.channel_dir = socket_dir()
        self.proc: subprocess.Popen | None = None
        self.pid: int | None = None
        self.restarts = 0
        self.last_exit: int | None = None
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._watcher: threading.Thread | None = None
        # the API token as the e-stop listener checks it (wire.EstopAuth fields), set by
        # RigService.share_estop_auth; a restarted rig process gets it in its configuration line
        self.estop_auth: Callable[[], dict] | None = None
        self.estop_port: int | None = None
        # the e-stop listener's socket, bound here and handed to every rig process: it outlives a
        # SIGKILLed rig process, so no other user can take the port before the next one starts
        self._estop_sock: socket.socket | None = None

    def _config_line(self, estop_auth: dict | None, estop_fd: int | None = None) -> bytes:
        cfg = {
            "settings": self.settings.model_dump(mode="json", exclude={"service": {"api_token"}}),
            "params": self.params.model_dump(mode="json"),
            "channel_dir": str(self.channel_dir),
            "estop_auth": estop_auth,  # the token's hash, never the token
            "estop_fd": estop_fd,  # the e-stop port's listening socket, inherited
        }
        return (json.dumps(cfg) + "\n").encode()

    def _estop_fd(self) -> int | None:
        """The e-stop port's socket (bound at the first spawn that can); None: the rig process binds it itself."""
        if self._estop_sock is None:
            from rig.sweep.estop_http import bind_listening

            s = self.settings.service
            try:
                self._estop_sock = bind_listening(s.host, s.estop_port)
            except OSError as err:
                log.error("cannot bind the e-stop port %s:%s here (%s); the rig process retries it", s.host,
                          s.estop_port, err.strerror or err)
                return None
        return self._estop_sock.fileno()

    def _spawn(self) -> None:
        fd = self._estop_fd()
        proc = subprocess.Popen([sys.executable, "-m", "rig.sweep.rig_process"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, close_fds=True, pass_fds=() if fd is None else (fd,))
        assert proc.stdin is not None and proc.stdout is not None
        auth = self.estop_auth() if self.estop_auth is not None else None
        proc.stdin.write(self._config_line(auth, fd))
        proc.stdin.flush()  # stdin stays open: its end tells the rig process that we are gone
        got: list[bytes] = []
        reader = threading.Thread(target=lambda: got.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        reader.start()
        reader.join(self.ready_timeout_s)
        line = got[0] if got else b""
        try:
            answer = json.loads(line) if line else {}
            ready, refusal = answer.get("ready"), answer.get("error")
        except (ValueError, AttributeError):
            ready, refusal = False, None
        if not ready:
            proc.kill()
            proc.wait(10)
            if isinstance(refusal, str):  # it said why (another service holds the store)
                raise RigProcessFailed(refusal)
            raise RigProcessFailed(f"the rig process did not come up within {self.ready_timeout_s:g} s "
                                   f"(exit code {proc.returncode}); its log above says why")
        with self._lock:
            self.proc, self.pid = proc, proc.pid
            self.estop_port = json.loads(line).get("estop_port")
        self._publish()
        log.info("rig process %s is up", proc.pid)
        self._reshare_if_rotated(auth)

    def _reshare_if_rotated(self, sent: dict | None) -> None:
        """A rotation while the rig process started could not reach it: send the hash again."""
        now = self.estop_auth() if self.estop_auth is not None else None
        if now is None or (sent is not None and now["sha256"] == sent["sha256"]):
            return
        from rig.protocol import wire
        from rig.api.channel import RigChannel

        try:
            RigChannel(self.channel_dir).call(wire.EstopAuth(**now), timeout=5.0)
        except RigError as err:
            log.error("the e-stop listener did not get the rotated token (%s); it refuses the new token "
                      "until the next rotation; POST /api/estop still works", err)

    def start(self) -> "RigSupervisor":
        self._spawn()
        self._watcher = threading.Thread(target=self._watch, name="rig-supervisor", daemon=True)
        self._watcher.start()
        return self

    def _watch(self) -> None:
        while not self._stopping.is_set():
            proc = self.proc
            assert proc is not None
            code = proc.wait()
            if self._stopping.is_set():
                return
            if code in SIGNAL_STOP_CODES and self._stopping.wait(SIGNAL_STOP_GRACE_S):
                # a signal to the whole group (Ctrl-C, a service manager's SIGTERM) stopped it cleanly
                # a moment before it reached this process too: the stop under way, not a crash
                return
            self.last_exit = code
            self._publish()
            log.error("the rig process %s exited with code %s; the PLC watchdog has zeroed the outputs. "
                      "Restarting it in %g s", proc.pid, code, RESTART_DELAY_S)
            self._close_pipes(proc)
            delay = RESTART_DELAY_S
            while not self._stopping.wait(delay):
                try:
                    self._spawn()
                    self.restarts += 1
                    self._publish()
                    break
                except (RigProcessFailed, OSError) as err:
                    delay = min(delay * 2, RESTART_MAX_DELAY_S)
                    log.error("restarting the rig process failed: %s; trying again in %g s", err, delay)

    @staticmethod
    def _close_pipes(proc: subprocess.Popen) -> None:
        for f in (proc.stdin, proc.stdout):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass

    def _publish(self) -> None:
        """What ``info()`` says, in the channel directory, for API workers in other processes
        (``SupervisorView``); written whole with os.replace."""
        proc = self.proc
        info = {"pid": self.pid, "restarts": self.restarts, "last_exit": self.last_exit,
                "estop_port": self.estop_port, "up": proc is not None and proc.poll() is None}
        tmp = self.channel_dir / f".{SUPERVISOR_FILE}.tmp"
        try:
            tmp.write_text(json.dumps(info))
            os.replace(tmp, self.channel_dir / SUPERVISOR_FILE)
        except OSError as err:  # health in the workers shows less; nothing else depends on it
            log.error("cannot write %s: %s", SUPERVISOR_FILE, err)

    def info(self) -> dict:
        proc = self.proc
        up = proc is not None and proc.poll() is None
        return {"pid": self.pid if up else None, "up": up, "restarts": self.restarts, "last_exit": self.last_exit}

    def stop(self) -> None:
        """SIGTERM: the rig process zeroes the outputs and closes the store; SIGKILL after ``STOP_TIMEOUT_S``."""
        self._stopping.set()
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                log.error("the rig process did not stop within %g s; killed", STOP_TIMEOUT_S)
                proc.kill()
                proc.wait(10)
        if proc is not None:
            self._close_pipes(proc)
        shutil.rmtree(self.channel_dir, ignore_errors=True)
        if self._estop_sock is not None:
            self._estop_sock.close()
            self._estop_sock = None

    def wait_restarted(self, previous_pid: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            info = self.info()
            if info["up"] and info["pid"] != previous_pid:
                return True
            time.sleep(0.05)
        return False



class SupervisorView:
    """An API worker's view of the supervisor in the ``rig serve`` main process: ``info()`` and
    ``estop_port`` as it last published them (``RigSupervisor._publish``; re-read when the file
    changes). ``up`` is the supervisor's word at its last change; a rig process that died since
    shows in health's ``plc`` (the channel does not answer) and here once it is restarted."""

    def __init__(self, channel_dir):
        from pathlib import Path

        self.path = Path(channel_dir) / SUPERVISOR_FILE
        self._seen: tuple | None = None
        self._info: dict = {"pid": None, "up": False, "restarts": 0, "last_exit": None, "estop_port": None}

    def _read(self) -> dict:
        try:
            st = os.stat(self.path)
            key = (st.st_ino, st.st_mtime_ns, st.st_size)
            if key != self._seen:
                self._info, self._seen = json.loads(self.path.read_text()), key
        except (OSError, ValueError):
            pass  # keep the last one read
        return self._info

    @property
    def estop_port(self) -> int | None:
        return self._read().get("estop_port")

    def info(self) -> dict:
        i = self._read()
        return {"pid": i.get("pid") if i.get("up") else None, "up": bool(i.get("up")),
                "restarts": i.get("restarts", 0), "last_exit": i.get("last_exit")}
