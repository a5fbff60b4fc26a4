"""The Dask executor against a scheduler that is not there: one clear line, soon (it opens sockets,
so it is not in tests/unit/test_executor.py, whose other tests run without a cluster)."""

from __future__ import annotations

import time

import pytest

from rig.errors import RigError
from rig.model.executor import DaskExecutor, LocalExecutor, make_executor


def test_unreachable_scheduler_is_a_one_line_error():
    t0 = time.monotonic()
    with pytest.raises(RigError, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:9") as err:
        DaskExecutor("tcp://127.0.0.1:9", connect_timeout_s=1.0)
    assert "\n" not in str(err.value)
    assert time.monotonic() - t0 < 30


def test_make_executor_is_local_without_an_address(monkeypatch):
    monkeypatch.delenv("RIG_DASK_SCHEDULER", raising=False)
    assert isinstance(make_executor(), LocalExecutor)
    monkeypatch.setenv("RIG_DASK_SCHEDULER", "tcp://127.0.0.1:9")
    with pytest.raises(RigError, match="127.0.0.1:9"):
        make_executor(connect_timeout_s=1.0)
