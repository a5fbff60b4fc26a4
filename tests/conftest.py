"""Fixtures shared by the test suite.

Tests never read /work/shared at run time: data made outside this project is
copied into tests/data (the practice sweeps as byte-identical .tar.xz archives).
"""

from __future__ import annotations

import tarfile
from pathlib import Path

import pytest

DATA_DIR = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """tests/data."""
    return DATA_DIR


@pytest.fixture(scope="session")
def practice_dir(tmp_path_factory):
    """``practice_dir(name) -> Path``: the practice sweep folder ``name`` (e.g. "practice_none").

    Unpacked from tests/data/NAME.tar.xz once per session into a temporary
    folder; treat it as read-only (copy it to change anything).
    """
    cache: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in cache:
            archive = DATA_DIR / f"{name}.tar.xz"
            if not archive.is_file():
                raise FileNotFoundError(f"no practice archive {archive}")
            dest = tmp_path_factory.mktemp(f"{name}_")
            with tarfile.open(archive, "r:xz") as tf:
                tf.extractall(dest, filter="data")
            folder = dest / name
            if not (folder / "sweep.csv").is_file():
                raise FileNotFoundError(f"{archive} holds no {name}/sweep.csv")
            cache[name] = folder
        return cache[name]

    return get


# ------------------------------------------------------------------ tiers (tests/README.md)
# Each test is marked with its tier, from the folder it is in: tests/unit, tests/integration,
# tests/browser, tests/perf. The markers are registered in pyproject.toml (--strict-markers).
TIERS = ("unit", "integration", "browser", "perf")
TESTS_DIR = Path(__file__).parent


@pytest.hookimpl(tryfirst=True)  # before -m selects on the markers set here
def pytest_collection_modifyitems(config, items):
    for item in items:
        parts = Path(item.path).resolve().relative_to(TESTS_DIR.resolve()).parts
        tier = parts[0] if len(parts) > 1 and parts[0] in TIERS else None
        if tier is None:
            raise pytest.UsageError(f"{item.nodeid}: a test file belongs in one of tests/{{{','.join(TIERS)}}}/")
        item.add_marker(getattr(pytest.mark, tier))
        if tier == "perf":  # timing under load: alone, after the parallel run (make test)
            item.add_marker(pytest.mark.serial)
        # Under `pytest -n N --dist loadgroup` (make test) the tests of one module that share a
        # module- or class-scoped fixture (an emulated PLC, a browser, a cluster, a whole load run)
        # stay on one worker, so that fixture is built once, not once per worker. Tests that name
        # their own group keep it.
        if item.get_closest_marker("xdist_group") is None and _shares_a_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


def _shares_a_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    # a session-scoped fixture of the test module itself (a cached diagnosis) is shared only by
    # its module's tests: they stay together too, or each worker would compute it again
    return any(fd.scope in ("module", "class", "package")
               or (fd.scope == "session" and getattr(fd.func, "__module__", None) == item.module.__name__)
               for defs in info.name2fixturedefs.values() for fd in defs)


# ------------------------------------------------------------------ the collector's pauses (rig.gcfreeze)
# A test process's heap grows with every test it has run; a full pass of the garbage collector
# over it took 200-380 ms (docs/reliability.md), and a pass that lands in a run stops the
# in-process PLC heartbeat past the emulated watchdog's 500 ms (a CI run failed so). The rig
# process freezes its start-up heap (rig.gcfreeze); here each test freezes what the earlier
# ones left, so its own passes visit only what it made. After at least COLLECT_EVERY tests, a
# full pass runs between two modules, where no module's PLC is running, so the earlier tests'
# garbage is still freed.
COLLECT_EVERY = 25
_tests_run = 0


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import gc

    global _tests_run
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
        _tests_run += 1
        if _tests_run >= COLLECT_EVERY and (nextitem is None or nextitem.module is not item.module):
            _tests_run = 0
            gc.collect()




class _CpuLog:
    """``RIG_TEST_CPU_LOG=FILE``: one JSON line a test (wall seconds; CPU seconds of this
    process and of its reaped children, setup and teardown included; its start and xdist worker), to see where make test's
    time goes (issue 28). A test's threads and those a module fixture left running count with it."""

    def __init__(self, path: str):
        self.path = path

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item, nextitem):
        import json
        import os
        import resource
        import time

        def cpu():
            s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
            return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime

        start = time.time()  # wall-clock start, to line the workers' logs up on one timeline
        t0, (a0, b0) = time.monotonic(), cpu()
        yield
        t1, (a1, b1) = time.monotonic(), cpu()
        with open(self.path, "a") as f:
            f.write(json.dumps({"id": item.nodeid, "wall": t1 - t0, "cpu": a1 - a0, "children": b1 - b0,
                                "start": start, "worker": os.environ.get("PYTEST_XDIST_WORKER", "")}) + "\n")


def pytest_configure(config):
    import os

    path = os.environ.get("RIG_TEST_CPU_LOG")
    if path:
        config.pluginmanager.register(_CpuLog(path), "rig-cpu-log")
