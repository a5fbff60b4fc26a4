"""rig.model quiets the thread pools beneath its kernel (rig/model/threads.py): OpenMP's idle
workers sleep, OpenBLAS runs one thread, also in a numpy loaded before rig.model; a value the
user set is kept. ``python -m bench threads`` measures the effect."""

from __future__ import annotations

import os

from threadpoolctl import threadpool_info

from rig.model import threads


def _blas_threads() -> set[int]:
    return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def test_the_model_sets_passive_openmp_and_one_blas_thread(monkeypatch):
    import numpy  # noqa: F401 - loaded before the call, as in most programs

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads, "_done", False)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):  # as numpy starts on a 2-core machine
        threads.quiet_thread_pools()
        assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1"  # for the processes started from here
        assert _blas_threads() == {1}  # and the BLAS already loaded


def test_a_value_the_user_set_is_kept(monkeypatch):
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    monkeypatch.setattr(threads, "_done", False)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):
        threads.quiet_thread_pools()
        assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE" and os.environ["OPENBLAS_NUM_THREADS"] == "2"
        assert _blas_threads() == {2}  # left alone
