"""rig.model's and rig.plc's names load their module on first use (rig/lazy.py, PEP 562)."""

from __future__ import annotations

import importlib

import pytest

import rig.model
import rig.plc


@pytest.mark.parametrize("package", [rig.model, rig.plc], ids=lambda p: p.__name__)
def test_each_name_is_its_modules_own_object(package):
    exports = package._EXPORTS
    names = [n for ns in exports.values() for n in ns]
    assert len(names) == len(set(names)), "a name exported from two modules"
    assert sorted(package.__all__) == sorted(names)  # the literal __all__ is the table
    for module, ns in exports.items():
        for name in ns:
            assert getattr(package, name) is getattr(importlib.import_module(f"{package.__name__}.{module}"), name)
            assert name in dir(package)
    with pytest.raises(AttributeError, match=f"module '{package.__name__}' has no attribute 'no_such_name'"):
        package.no_such_name  # noqa: B018


def test_a_submodule_is_still_imported_by_name():
    from rig.model import numerics  # a submodule, not an exported name: Python's own fallback
    from rig.plc import interface

    assert numerics.__name__ == "rig.model.numerics" and interface.__name__ == "rig.plc.interface"
