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
