"""The diagnosis process dies mid-diagnosis: a clear error, the pool closed completely, the next one works.

A dead pool used to be dropped with ``shutdown(wait=False)``, which forgets its manager thread: the
thread then released the pool's semaphores on its own, possibly during the rig process's exit
(the "leaked semaphore" warning that close_pool cured at a normal stop, test_close_pool.py).
"""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from rig.protocol.errors import DiagnosisInputError
from rig.sweep.core import DiagnosisFailed
from tests.stack import rig_stack


def test_a_killed_diagnosis_process_is_a_clear_error_and_its_pool_is_closed(tmp_path):
    with rig_stack(tmp_path) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [100], "periods": 6}).json()["id"]
        assert st.wait_state(sid, {"done", "failed"}, timeout=120)["state"] == "done"
        core = st.rig
        box: dict = {}

        def diagnose():
            try:
                box["result"] = core.diagnose(sid)
            except BaseException as err:  # noqa: BLE001 - inspected below
                box["error"] = err

        t = threading.Thread(target=diagnose, daemon=True)
        t.start()
        deadline = time.monotonic() + 60
        while True:
            pool = core._diagnosis_pool
            procs = list((getattr(pool, "_processes", None) or {}).values()) if pool is not None else []
            if procs:
                break
            assert time.monotonic() < deadline and t.is_alive(), f"no diagnosis process was seen: {box}"
            time.sleep(0.01)
        manager = pool._executor_manager_thread
        os.kill(procs[0].pid, signal.SIGKILL)
        t.join(60)
        assert not t.is_alive(), "the diagnosis call did not return after its process died"
        err = box.get("error")
        assert isinstance(err, DiagnosisFailed), box
        assert "the diagnosis process failed" in str(err)
        # the dead pool was closed completely before the call returned, and dropped
        assert core._diagnosis_pool is None
        assert manager is None or not manager.is_alive(), "the dead pool's manager thread is still running"
        assert not any(p.is_alive() for p in procs)
        # and the next diagnosis gets a pool of its own and an answer from it: for this one-frequency
        # sweep the diagnosis process's own refusal (a fit would add a minute of CPU to the suite)
        with pytest.raises(DiagnosisInputError, match="needs at least 3"):
            core.diagnose(sid)
        assert core._diagnosis_pool is not None and core._diagnosis_pool is not pool
