"""A folder that is not there is called missing ("no such folder: X"), not "not a folder" or the OS's
"No such file or directory", and is found before anything waits for it."""

from __future__ import annotations

import contextlib
import io

from rig.cli import main


def run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()


def test_a_missing_folder_is_called_missing(tmp_path):
    gone = tmp_path / "not_there"
    for argv in (["import", str(gone)], ["diagnose", str(gone)]):
        rc, err = run_cli(argv)
        assert rc == 2 and err.strip().splitlines()[-1].endswith(f"error: no such folder: {gone}"), (argv, err)
    rc, err = run_cli(["commission", "--plc", "127.0.0.1:1", "--export-dir", str(gone), "--no-record"])
    assert rc == 2 and f"--export-dir: no such folder: {gone}" in err and len(err.strip().splitlines()) == 1, err
    (tmp_path / "a_file").write_text("x")
    rc, err = run_cli(["import", str(tmp_path / "a_file")])
    assert rc == 2 and "is not a folder" in err, err


def test_a_file_to_write_into_a_missing_folder_names_the_folder(tmp_path, monkeypatch):
    import rig.model.cli

    target = tmp_path / "plots" / "paper.png"

    def write_plot(args):
        target.write_bytes(b"")  # as `rig paper --plot plots/paper.png` does, its folder not there
        return 0

    monkeypatch.setattr(rig.model.cli, "cmd_simulate", write_plot)
    rc, err = run_cli(["simulate", "--frequency", "20", "--command", "50"])
    assert rc == 2 and err.strip() == f"rig simulate: error: {target}: no such folder: {target.parent}", err
