"""One service per store, between real processes: a second `rig demo` (or `rig serve`) on the
database of a running one is refused with one line naming the database and the pid of the holder
(its rig process), exit 2; once the first stops, a new one starts; a SIGKILLed holder leaves no
lock behind (flock: the kernel releases it with the process)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rig.store.writer_lock import StoreInUse, WriterLock
from tests.stack import free_port

pytestmark = pytest.mark.timeout(240)
RIG = Path(sys.executable).with_name("rig")
TOKEN = "writer-lock-test-token"

HOLDER = """
import sys, time
from rig.store.writer_lock import WriterLock
WriterLock(sys.argv[1]).acquire()
print("held", flush=True)
time.sleep(600)
"""


def test_a_sigkilled_holder_leaves_no_stale_lock(tmp_path):
    db = tmp_path / "rig.db"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(db)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        with pytest.raises(StoreInUse, match=f"pid {proc.pid}"):
            WriterLock(db).acquire()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert (tmp_path / "rig.db.writer.lock").exists()  # the file stays, with the dead pid in it ...
    with WriterLock(db) as lock:  # ... and locks nothing
        assert lock.held


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


class Demo:
    def __init__(self, data: Path):
        self.proc = subprocess.Popen([str(RIG), "demo", "--fast", "--data", str(data), "--port", str(free_port()),
                                      "--estop-port", str(free_port())],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=data.parent,
                                     env={**os.environ, "RIG_API_TOKEN": TOKEN})
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True).start()  # type: ignore[arg-type]
        deadline = time.monotonic() + 120
        while not any("Ctrl-C stops the demo" in line for line in self.lines):
            assert self.proc.poll() is None and time.monotonic() < deadline, "".join(self.lines)[-3000:]
            time.sleep(0.1)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def _refused(argv: list[str], **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(RIG), *argv], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **env})


def test_a_second_service_on_one_database_is_refused_until_the_first_stops(tmp_path):
    data = tmp_path / "demo"
    db = data / "demo.db"
    first = Demo(data)
    try:
        second = _refused(["demo", "--fast", "--data", str(data), "--port", str(free_port()),
                           "--estop-port", str(free_port())], RIG_API_TOKEN=TOKEN)
        assert second.returncode == 2, second.stderr
        (line,) = second.stderr.strip().splitlines()
        assert line.startswith(f"rig demo: error: store {db}: ") and "in use by another rig service (pid " in line
        holder = int(line.split("(pid ", 1)[1].split(",", 1)[0])
        assert _parent(holder) == first.proc.pid  # the first demo's rig process holds it
        serve = _refused(["serve", "--db", str(db), "--port", str(free_port()), "--estop-port", str(free_port()),
                          "--export-dir", str(tmp_path / "exports"), "--plc", "127.0.0.1:9"], RIG_API_TOKEN=TOKEN)
        assert serve.returncode == 2 and f"pid {holder}," in serve.stderr, serve.stderr
        assert len(serve.stderr.strip().splitlines()) == 1, serve.stderr
    finally:
        first.stop()
    assert first.proc.returncode == 130, "".join(first.lines)[-3000:]  # Ctrl-C: "rig demo: interrupted"
    third = Demo(data)  # the first stopped: its lock went with it
    try:
        assert third.proc.poll() is None
    finally:
        third.stop()
