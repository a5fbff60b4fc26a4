"""The API token off the command line: ``--token-file PATH`` (private files only) and
``RIG_API_TOKEN`` for ``rig demo`` and ``rig serve``; ``rig demo --token`` still works, with a
warning, because a command line is readable by every local user (ps, /proc/PID/cmdline)."""

from __future__ import annotations

import argparse
import contextlib
import io
import os

import pytest

from rig.cli import main
from rig.errors import ConfigError
from rig.settings import TOKEN_ENV, read_token_file
from rig.sim.demo import TOKEN_ON_COMMAND_LINE, demo_token

TOKEN = "file-token-12345"


def token_file(tmp_path, mode: int, text: str = TOKEN + "\n", name: str = "token"):
    f = tmp_path / name
    f.write_text(text, encoding="ascii")
    os.chmod(f, mode)
    return f


def run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()


@pytest.mark.parametrize("mode", [0o600, 0o400])
def test_a_private_file_gives_its_token_without_the_newline(tmp_path, mode):
    assert read_token_file(token_file(tmp_path, mode)) == TOKEN
    assert read_token_file(token_file(tmp_path, mode, TOKEN + "\r\n", "crlf")) == TOKEN
    assert read_token_file(token_file(tmp_path, mode, TOKEN, "bare")) == TOKEN


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o620])
def test_a_file_others_can_read_or_change_is_refused_naming_it_and_its_mode(tmp_path, mode):
    f = token_file(tmp_path, mode)
    with pytest.raises(ConfigError) as err:
        read_token_file(f)
    assert str(f) in str(err.value) and f"mode {mode:04o}" in str(err.value) and "chmod 600" in str(err.value)


def test_a_missing_empty_or_odd_file_is_refused_naming_it(tmp_path):
    with pytest.raises(ConfigError, match="cannot open the token file"):
        read_token_file(tmp_path / "absent")
    with pytest.raises(ConfigError, match="is empty"):
        read_token_file(token_file(tmp_path, 0o600, "\n", "empty"))
    with pytest.raises(ConfigError, match="not a regular file"):
        os.chmod(tmp_path, 0o700)
        read_token_file(tmp_path)
    with pytest.raises(ConfigError, match="over 4096 bytes"):
        read_token_file(token_file(tmp_path, 0o600, "x" * 5000, "big"))


def args(token=None, token_file=None):
    return argparse.Namespace(token=token, token_file=None if token_file is None else str(token_file))


def test_the_demo_takes_the_file_then_the_option_then_the_environment_then_a_random_one(tmp_path, monkeypatch):
    f = token_file(tmp_path, 0o600)
    monkeypatch.setenv(TOKEN_ENV, "env-token-12345")
    assert demo_token(args(token_file=f)) == TOKEN
    assert TOKEN_ENV not in os.environ  # the rig process started next does not inherit it
    monkeypatch.setenv(TOKEN_ENV, "env-token-12345")
    assert demo_token(args(token="option-token-1")) == "option-token-1"
    monkeypatch.setenv(TOKEN_ENV, "env-token-12345")
    assert demo_token(args()) == "env-token-12345" and TOKEN_ENV not in os.environ
    assert len(demo_token(args())) >= 20
    with pytest.raises(ConfigError, match="not both"):
        demo_token(args(token="option-token-1", token_file=f))


@pytest.mark.parametrize("command", [["demo", "--fast"], ["serve"]])
def test_a_readable_token_file_stops_the_command_before_anything_starts(tmp_path, command):
    f = token_file(tmp_path, 0o644)
    rc, err = run_cli([*command, "--token-file", str(f)])
    assert rc == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and str(f) in err and "mode 0644" in err, err


def test_serve_reads_its_token_from_the_file(tmp_path, monkeypatch):
    """The file's token is the one the service is guarded by (it stops at the next step here: the ports)."""
    import rig.auth.token_guard
    import rig.ports

    seen = []
    real = rig.auth.token_guard.TokenGuard

    def guard(token, *a, **kw):
        seen.append(token)
        return real(token, *a, **kw)

    def stop(*a, **kw):
        raise ConfigError("stopped before the ports")

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    monkeypatch.setattr(rig.auth.token_guard, "TokenGuard", guard)
    monkeypatch.setattr(rig.ports, "check_ports_free", stop)
    rc, err = run_cli(["serve", "--token-file", str(token_file(tmp_path, 0o600)), "--db", str(tmp_path / "rig.db"),
                       "--export-dir", str(tmp_path / "exports")])
    assert rc == 2 and "stopped before the ports" in err and seen == [TOKEN]


def test_demo_token_on_the_command_line_works_and_warns(tmp_path, monkeypatch):
    import rig.ports

    def stop(*a, **kw):
        raise ConfigError("stopped before the ports")

    monkeypatch.setattr(rig.ports, "check_ports_free", stop)
    monkeypatch.chdir(tmp_path)
    rc, err = run_cli(["demo", "--fast", "--token", "option-token-1", "--data", str(tmp_path / "demo")])
    assert rc == 2 and err.splitlines()[0] == TOKEN_ON_COMMAND_LINE and "stopped before the ports" in err
    rc, err = run_cli(["demo", "--fast", "--token", "T"])  # a refused token: its one line, no warning
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "the API token is not usable" in err
