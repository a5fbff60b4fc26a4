"""The store's schema, one module per version: ``vN.SQL`` takes a database from version N - 1 to
N, and its docstring says why the version was made. ``SCRIPTS[n]`` is the script to version
``n + 1``; rig.store.schema applies them. Scripts are only ever appended: a released one is never
edited, because databases in the field were built by it (tests/unit/test_store_migrations.py
upgrades a database of every old version and compares it with a fresh one).
"""

from __future__ import annotations

from rig.store.migrations import v1, v2, v3, v4, v5, v6, v7

_MODULES = (v1, v2, v3, v4, v5, v6, v7)
assert [m.VERSION for m in _MODULES] == list(range(1, len(_MODULES) + 1)), "the versions must follow each other"

SCRIPTS: tuple[str, ...] = tuple(m.SQL for m in _MODULES)
