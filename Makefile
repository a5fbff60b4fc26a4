# Two set-up commands on a fresh machine: `make demo` and `make test`.
# Both create .venv and install the package into it first.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint mutate bench clean

# Python writes its byte-code caches (__pycache__, git-ignored) even where the environment says
# not to (PYTHONDONTWRITEBYTECODE=1, as on this project's machines): without them every process
# compiles every module it imports, the rig package and pytest's rewritten test modules included,
# again (collecting the suite: 13 s a process without them, 6 s with; every xdist worker, `rig serve`
# and CLI process of the tests pays it).
export PYTHONDONTWRITEBYTECODE :=

# pip --no-compile: pip would byte-compile every module of every package (plotly's thousands,
# dask's, mypy's), most never imported; Python compiles what is imported, once, on first use
# (the export above). A fresh clone's install: 1 min 9 s with, 31 s without (2026-12-25).
$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile -e '.[test]'
	# python-snap7 2.x (native snap7) as a foreign S7 server/client for tests/integration/test_plc_identify.py;
	# it cannot share an environment with 3.x, so it lives in a folder of its own (PYTHONPATH)
	$(PY) -m pip install -q --no-compile --no-deps --upgrade --target $(VENV)/snap7v2 'python-snap7>=2,<3'
	touch $(STAMP)

# The main job: emulated rig + service on SQLite + dashboard, paper sweep at real time.
demo: $(STAMP)
	$(VENV)/bin/rig demo

# Every tier (tests/README.md): in parallel on TEST_WORKERS pytest-xdist workers (the tests of a
# module that share a module-scoped fixture stay on one worker), then the `serial` tests alone:
# those hold the product's wall-clock bounds (heartbeat, watchdog, e-stop), which the suite's own
# parallel load must not be what decides.
# 4 on this 2-core machine: much of the suite waits on sockets and the emulator's real time, and
# the diagnoses no longer spin library threads (rig/model/threads.py): -n 4 took 7 min 28 s of
# parallel phase, -n 3 8 min 24 s (RIG_TEST_CPU_LOG, 2026-12-25).
TEST_WORKERS ?= 4
# rig.model.warmup first: numba compiles the kernels into its cache once, not in every worker at once.
# --durations=15: the slowest tests, at the end of every run (where make test's time goes, issue 28).
# The warm-up, then a collection, beside lint on the other core: a fresh clone's first pytest process
# compiles what the suite imports and rewrites its test modules (22 s; 7 s once cached). Done once
# here, the workers find it all cached; four of them at once had each done it (about 60 CPU seconds).
# The collection's own result is not the test's: the run after it reports any collection error.
# The warm-up's and lint's are.
test: $(STAMP)
	( $(PY) -m rig.model.warmup && { $(PY) -m pytest -q --collect-only >/dev/null 2>&1 || true; } ) & w=$$!; \
	  $(MAKE) --no-print-directory lint; rc=$$?; wait $$w || rc=1; exit $$rc
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup -m "not serial" --durations=15
	$(PY) -m pytest -q -m serial

# The unit tier only (tests/unit: no sockets, no processes, no sleeps), on both cores.
test-fast: $(STAMP)
	$(PY) -m rig.model.warmup
	$(PY) -m pytest -q -n 2 -m unit tests/unit

# Lint (ruff: pyflakes, statement errors, bugbear) and type-check rig/ (mypy); config in pyproject.toml.
lint: $(STAMP)
	$(PY) -m ruff check rig tests bench
	$(PY) -m mypy

# Mutation testing (slow, not part of `make test`): docs/reliability.md, "Mutation testing".
mutate: $(STAMP)
	nice -n 10 $(PY) -m tests.mutation

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache mutants
