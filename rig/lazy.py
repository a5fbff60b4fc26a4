"""A package's names that load their module on first use (PEP 562): rig.model's and rig.plc's.

A process that needs one light module of such a package (the API process: the parameters, the
PLC's error kinds) then does not load its heavy ones (numba and the kernel, python-snap7).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_names(package: str, namespace: dict[str, Any],
               exports: Mapping[str, tuple[str, ...]]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The package's ``__getattr__`` and ``__dir__`` for ``exports`` ({module: names}).

    A name is looked up in its module on first use and kept in ``namespace`` (the package's
    globals), so the lookup runs once; a name not exported is an AttributeError as usual.
    """
    module_of = {name: module for module, names in exports.items() for name in names}

    def __getattr__(name: str) -> Any:
        module = module_of.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(module_of))

    return __getattr__, __dir__
