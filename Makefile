# Two set-up commands on a fresh machine: `make demo` and `make test`.
# Both create .venv and install the package into it first.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	# python-snap7 2.x (native snap7) as a foreign S7 server/client for tests/test_plc_identify.py;
	# it cannot share an environment with 3.x, so it lives in a folder of its own (PYTHONPATH)
	$(PY) -m pip install -q --no-deps --upgrade --target $(VENV)/snap7v2 'python-snap7>=2,<3'
	touch $(STAMP)

# The main job: emulated rig + service on SQLite + dashboard, paper sweep at real time.
demo: $(STAMP)
	$(VENV)/bin/rig demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
