"""The import contract, by package and process (issue 28).

- The emulator (rig.sim) is test equipment that ships with the package for `rig demo` and
  `rig emulator`; the service's own code must never depend on it.
- The rig process's package (rig.sweep), with what it imports (rig.protocol, the rig-process
  parts of rig.auth, rig.plc, rig.store, rig.model, rig.vibxpert), never loads the web side:
  rig.api, rig.dashboard, FastAPI, Starlette, uvicorn, nor the API's token guard.
- The API process's package (rig.api) loads of rig.sweep only the modules both processes use
  (``SHARED_WITH_THE_API``), never the rig process's own (core, runner, PLC driver, e-stop
  listener, channel servers, ...).
- The shared vocabulary (rig.protocol) loads neither process's package, nor rig.auth.

Checked by importing each module in a fresh interpreter and looking at what got loaded, so an
indirect import (a module that imports a module that imports rig.sim) is caught as well as a
direct one. What a function imports when it runs (a lazy import) is not seen that way: the
lazy imports of rig.api from the rig process's own modules are read from the source instead, and
must be the few listed in ``LAZY_FROM_THE_RIG_PROCESS``, each with its reason.
"""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path

import rig

GUARDED = ("rig.api", "rig.auth", "rig.protocol", "rig.sweep", "rig.plc", "rig.store", "rig.model", "rig.vibxpert",
           "rig.diagnose", "rig.dashboard")
WEB = ("rig.api", "rig.dashboard", "rig.auth.token_guard", "fastapi", "starlette", "uvicorn")
# the modules of rig.sweep that the API process loads too (each named in README.md's "What is where")
SHARED_WITH_THE_API = ("rig.sweep.eta", "rig.sweep.events", "rig.sweep.model_versions", "rig.sweep.paths",
                       "rig.sweep.unrecorded")


def _service_modules() -> list[str]:
    names = []
    for info in pkgutil.walk_packages(rig.__path__, "rig."):
        if info.name.startswith(GUARDED) and not info.name.endswith("__main__"):
            names.append(info.name)
    return names


def _in(package: str) -> list[str]:
    return [m for m in _service_modules() if m == package or m.startswith(package + ".")]


def _pulled_in(modules: list[str], forbidden: tuple[str, ...]) -> str:
    """Imports ``modules`` one by one in a fresh interpreter; the first that loads a module of the
    ``forbidden`` packages, with what it loaded ('' when none does)."""
    code = (
        "import importlib, sys\n"
        f"forbidden = {forbidden!r}\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        "    bad = sorted(m for m in sys.modules if any(m == f or m.startswith(f + '.') for f in forbidden))\n"
        "    if bad:\n"
        "        print(name, bad); sys.exit(1)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    return "" if proc.returncode == 0 else f"{proc.stdout}{proc.stderr}"


def test_the_service_packages_never_import_the_emulator():
    modules = _service_modules()
    assert "rig.api.app" in modules and "rig.plc.client" in modules and "rig.sweep.runner" in modules
    bad = _pulled_in(modules, ("rig.sim",))
    assert not bad, f"a service module pulls in the emulator: {bad}"


def test_the_emulator_ships_inside_the_package():
    import rig.sim.emulator

    assert rig.sim.emulator.__file__.startswith(rig.__path__[0])


RIG_PROCESS = ("rig.sweep", "rig.protocol", "rig.auth.token_record", "rig.auth.listener", "rig.auth.origins",
               "rig.plc", "rig.store", "rig.model", "rig.vibxpert")


def test_the_rig_process_never_imports_the_web_side():
    """The rig process (PLC client, heartbeat, runner, e-stop listener) serves no HTTP reads: no
    module of its package, nor of what it uses, loads the API's modules, nor FastAPI with them."""
    modules = [m for m in _service_modules() if m.startswith(RIG_PROCESS)]
    assert "rig.sweep.rig_process" in modules and "rig.sweep.estop_http" in modules
    assert set(_in("rig.sweep")) <= set(modules) and "rig.auth.listener" in modules
    bad = _pulled_in(modules, WEB)
    assert not bad, f"a module of the rig process pulls in the web side: {bad}"


def test_the_api_loads_only_the_shared_modules_of_the_rig_process():
    """The API process sends commands over the channel; the rig process's own modules (core,
    runner, PLC driver, e-stop listener, channel servers, ...) are never loaded by rig.api."""
    sweep = _in("rig.sweep")
    assert set(SHARED_WITH_THE_API) <= set(sweep), "a shared module was moved or renamed: update the list"
    internal = tuple(m for m in sweep if m != "rig.sweep" and m not in SHARED_WITH_THE_API)
    assert {"rig.sweep.core", "rig.sweep.runner", "rig.sweep.plc_driver", "rig.sweep.estop_http",
            "rig.sweep.channel", "rig.sweep.rig_process"} <= set(internal)
    api = _in("rig.api")
    assert "rig.api.app" in api and "rig.api.service" in api and "rig.api.supervisor" in api
    bad = _pulled_in(api, internal)
    assert not bad, f"an API module pulls in a module of the rig process's own: {bad}"


def test_the_protocol_loads_neither_process():
    modules = _in("rig.protocol")
    assert "rig.protocol.wire" in modules and "rig.protocol.channel" in modules
    bad = _pulled_in(modules, ("rig.sweep", "rig.api", "rig.auth", "rig.dashboard", "fastapi", "starlette", "uvicorn"))
    assert not bad, f"a module of rig.protocol pulls in a process's package: {bad}"


# What rig.api imports inside a function (when the call runs) from the rig process's own modules.
LAZY_FROM_THE_RIG_PROCESS = {
    ("rig.api.cli", "rig.sweep.rig_process"): "the one-process layout's PLC reconnect (_retry_connect_in_background)",
    ("rig.api.cli", "rig.sweep.plc_driver"): "the PLC's address in the start-up line of `rig serve`",
    ("rig.api.worker", "rig.sweep.plc_driver"): "the PLC's address in the start-up line of `rig serve --workers N`",
    ("rig.api.supervisor", "rig.sweep.estop_http"): "bind_listening: the serve process binds the e-stop port once "
                                                    "and hands it to every rig process it starts (issue 25.4)",
    ("rig.api.confirmation", "rig.sweep.simulator"): "simulate_point_from_counts: a point re-simulated against a version",
}


def _imports_of(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)  # from rig.sweep import core
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_the_api_imports_the_rig_processs_own_modules_lazily_only_where_listed():
    sweep = set(_in("rig.sweep"))
    internal = sweep - {"rig.sweep"} - set(SHARED_WITH_THE_API)
    found = set()
    for name in _in("rig.api"):
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None
        found.update((name, m) for m in _imports_of(Path(spec.origin)) if m in internal)
    assert found == set(LAZY_FROM_THE_RIG_PROCESS), (
        f"new: {sorted(found - set(LAZY_FROM_THE_RIG_PROCESS))}; gone: {sorted(set(LAZY_FROM_THE_RIG_PROCESS) - found)}")


KERNEL = ("numba", "llvmlite", "rig.model.kernel", "rig.model.simulate")
PLC_CLIENT = ("snap7", "rig.plc.client")


def test_the_api_process_loads_neither_the_kernel_nor_the_plc_client_at_import():
    """`rig serve` and its workers start without numba and
    without python-snap7 (the rig process is the only PLC client): rig.model's and rig.plc's names
    load their module on first use, and the API loads the kernel at its first re-simulation
    (rig.api.confirmation), not at import. Importing rig.api.app: 0.90 CPU s and 127 MB max RSS
    before, 0.50 s and 60 MB after."""
    api = _in("rig.api")
    bad = _pulled_in(api, KERNEL + PLC_CLIENT)
    assert not bad, f"an API module loads the model's kernel or the PLC client at import: {bad}"
    # both are still where a caller asks for them by the package's name
    code = ("import sys, rig.model as m, rig.plc as p; m.simulate_batch; p.PlcClient; "
            "sys.exit(0 if {'numba', 'snap7'} <= set(sys.modules) else 1)")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
