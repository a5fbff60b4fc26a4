"""Issue 25 item 6, against ``rig serve`` (1 and 2 API workers) on the emulated rig: the token is in
the environment of no process rig serve starts (the rig process, the API workers), and the
database is not world-readable."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from rig.sim.testing import wait_until
from tests.serve_rig import stop_served
from tests.stack import TOKEN, free_port


def _descendants(pid: int) -> set[int]:
    parent: dict[int, int] = {}
    for st in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent[int(st.parent.name)] = int(st.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parent.items() if pp == p}
        out |= kids
        todo += list(kids)
    return out


def _health(url):
    try:
        return httpx.get(f"{url}/api/health", timeout=2)
    except httpx.HTTPError:
        return None


@pytest.mark.parametrize("workers", [1, 2])
def test_no_process_of_rig_serve_holds_the_token_and_the_database_is_private(tmp_path, workers):
    from rig.sim.emulator import EmulatedPlc

    emu = EmulatedPlc(export_dir=tmp_path / "exports", time_scale=1.0).start()
    port, estop_port, db = free_port(), free_port(), tmp_path / "rig.db"
    cfg = tmp_path / "rig.toml"
    base = (Path(__file__).resolve().parents[2] / "config" / "rig.toml").read_text()
    cfg.write_text(base.replace("estop_port = 8001", f"estop_port = {estop_port}"))
    cmd = [sys.executable, "-m", "rig.cli", "serve", "--config", str(cfg), "--workers", str(workers), "--port", str(port),
           "--db", str(db), "--export-dir", str(tmp_path / "exports"), "--plc", f"127.0.0.1:{emu.port}"]
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen(cmd, env={**os.environ, "RIG_API_TOKEN": TOKEN}, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until(lambda: proc.poll() is not None or _health(url) is not None, 180, 0.2, "rig serve up")  # workers start slowly on a loaded machine
        assert proc.poll() is None, (tmp_path / "serve.log").read_text()
        h = _health(url).json()
        rig_pid = h["rig_process"]["pid"]
        kids = _descendants(proc.pid)
        assert rig_pid in kids
        if workers > 1:
            assert h["api_process"]["pid"] in kids
        for pid in kids:
            try:
                env = Path(f"/proc/{pid}/environ").read_bytes()
            except OSError:
                continue  # gone meanwhile
            assert b"RIG_API_TOKEN" not in env and TOKEN.encode() not in env, f"process {pid} holds the token"
        # a call with the token still works: the token is held in memory, not in the environment
        r = httpx.post(f"{url}/api/sweeps/999999/pause", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5)
        assert r.status_code in (404, 409)
        for f in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
            if f.exists():
                assert stat.S_IMODE(os.stat(f).st_mode) & 0o077 == 0, f"{f.name} is {oct(os.stat(f).st_mode)}"
    finally:
        stop_served(proc, log, emu)
