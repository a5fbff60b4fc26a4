"""The emulator (rig.sim) is test equipment that ships with the package for `rig demo` and
`rig emulator`; the service's own code must never depend on it.

Checked by importing each service module in a fresh interpreter and looking at what got
loaded, so an indirect import (a module that imports a module that imports rig.sim) is caught
as well as a direct one.
"""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import rig

GUARDED = ("rig.api", "rig.sweep", "rig.plc", "rig.store", "rig.model", "rig.vibxpert", "rig.diagnose", "rig.dashboard")


def _service_modules() -> list[str]:
    names = []
    for info in pkgutil.walk_packages(rig.__path__, "rig."):
        if info.name.startswith(GUARDED) and not info.name.endswith("__main__"):
            names.append(info.name)
    return names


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


SAFETY_PATH = ("rig.plc", "rig.store", "rig.model", "rig.vibxpert", "rig.sweep.rig_process", "rig.sweep.core",
               "rig.sweep.runner", "rig.sweep.estop_http", "rig.sweep.channel")


def test_the_rig_process_never_imports_the_web_side():
    """The rig process (PLC client, heartbeat, runner, e-stop listener) serves no HTTP reads: it
    must not load the API's modules, nor FastAPI with them."""
    modules = [m for m in _service_modules() if m.startswith(SAFETY_PATH)]
    assert "rig.sweep.rig_process" in modules and "rig.sweep.estop_http" in modules
    bad = _pulled_in(modules, ("rig.api", "rig.dashboard", "fastapi", "starlette"))
    assert not bad, f"a module of the rig process pulls in the web side: {bad}"
