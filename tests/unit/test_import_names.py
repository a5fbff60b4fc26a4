"""Issue 25, a smaller one: importing a folder whose run file name holds a newline gave a 500 (the
store's ValueError); it is a SweepFolderError (422) naming the manifest's line."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rig.model.params import DEFAULT_CONFIG, load_params
from rig.store import Store
from rig.sweep.core import RigCore
from rig.vibxpert.errors import SweepFolderError
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import parse_manifest
from rig.vibxpert.writer import write_export


@pytest.mark.parametrize("name", ["run\n1.txt", "run\t1.txt", "run\x7f1.txt"])
def test_a_control_character_in_a_listed_name_is_refused_naming_the_line(name):
    text = f'file,frequency_hz,command_pct,valves\n"{name}",20,60,single\nb.txt,20,60,dual\n'
    with pytest.raises(SweepFolderError) as err:
        parse_manifest(text, "sweep.csv")
    assert err.value.line in (2, 3) and "control character" in str(err.value)  # the record spans lines 2-3 with a newline


def test_the_import_is_a_422_not_a_500(tmp_path):
    root = tmp_path / "sweeps"
    folder = root / "s1"
    folder.mkdir(parents=True)
    rec = ExportRecord("acceleration", "g", 2560.0, np.zeros(64))
    write_export(folder / "run\n1.txt", rec)
    write_export(folder / "b.txt", rec)
    (folder / "sweep.csv").write_text('file,frequency_hz,command_pct,valves\n"run\n1.txt",20,60,single\nb.txt,20,60,dual\n')
    store = Store(tmp_path / "rig.db")
    core = SimpleNamespace(settings=SimpleNamespace(service=SimpleNamespace(export_root=str(root))), store=store,
                           params=load_params(DEFAULT_CONFIG))
    try:
        with pytest.raises(SweepFolderError) as err:  # a ValueError of rig's: the API answers 422
            RigCore.import_folder(core, "s1")
        assert "control character" in str(err.value)
        assert store.list_sweeps() == []  # nothing stored
    finally:
        store.close()
