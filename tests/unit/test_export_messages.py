"""``rig export`` that finds nothing says which store it searched and where the demo's store is
(issue 24: after ``make demo``, ``rig export 1 DIR`` said only "there is no sweep 1")."""

from __future__ import annotations

import argparse
import contextlib
import io

from rig.cli import build_parser, main
from rig.store.cli import DEMO_DB
from rig.store.store import Store


def _run(*argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(list(argv))
    return code, err.getvalue()


def _demo_store(root, sweeps=1):
    (root / DEMO_DB).parent.mkdir(parents=True)
    with Store(root / DEMO_DB) as store:
        for _ in range(sweeps):
            store.create_sweep("demo", {}, {}, "test", {})


def test_the_demo_store_named_is_the_one_rig_demo_writes():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    data = next(a.default for a in sub.choices["demo"]._actions if a.dest == "data")
    assert DEMO_DB.parent.as_posix() == data and DEMO_DB.name == "demo.db"


def test_no_store_where_the_config_points_names_it_and_the_demo_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RIG_CONFIG", raising=False)
    _demo_store(tmp_path)
    code, err = _run("export", "1", "out")
    assert code == 2
    assert "store var/rig.db" in err and "--db was not given" in err
    assert f"--db {DEMO_DB}" in err
    assert not (tmp_path / "var" / "rig.db").exists()  # no empty store made by the search


def test_a_missing_sweep_names_the_store_and_what_it_holds(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _demo_store(tmp_path, sweeps=3)
    code, err = _run("export", "7", "out", "--db", str(DEMO_DB))
    assert code == 2
    assert f"store {DEMO_DB}" in err and "there is no sweep 7 in this store" in err and "sweeps 1-3" in err
    assert "rig demo" not in err  # --db was given: no hint about another store


def test_the_help_names_a_document_that_exists():
    from pathlib import Path

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        main(["export", "--help"])
    text = " ".join(out.getvalue().split())
    assert "measurements.md" not in text and "docs/vibxpert.md" in text
    assert (Path(__file__).resolve().parents[2] / "docs" / "vibxpert.md").is_file()
