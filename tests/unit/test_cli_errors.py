"""Every subcommand's bad arguments give one line and exit 2, never a traceback (issue 11, item 3).

Hypothesis draws command lines from each subcommand's options with plausible and garbage
values and runs them in-process through ``rig.cli.main``. Only a subset that cannot block is
drawn: ``serve`` runs without a token, ``demo`` always gets a short ``--token`` and
``emulator`` an impossible ``--port``, so all three fail before anything listens; ``paper`` and
``diagnose`` only get inputs they must refuse (their valid runs take minutes). Everything
else, valid or not, runs for real.
"""

from __future__ import annotations

import contextlib
import io
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.cli import EXIT_INTERNAL, main
from rig.vibxpert.record import ExportRecord
from rig.vibxpert.sweep_folder import SweepRun, run_duration_s, write_sweep

ERROR_LINE = re.compile(r"^rig( [a-z]+)?: error: \S", re.M)


@pytest.fixture(scope="module")
def place(tmp_path_factory):
    """A scratch working directory with the files the command lines point at."""
    root = tmp_path_factory.mktemp("cli")
    (root / "empty").mkdir()
    (root / "not_toml.toml").write_text("[model\nmass = ", encoding="utf-8")
    (root / "bad_physics.toml").write_text("[model]\nmass = -5.0\n", encoding="utf-8")
    (root / "bad_service.toml").write_text("[service]\nport = 70000\n", encoding="utf-8")
    (root / "unknown_key.toml").write_text("[model]\nmass_typo = 1.0\n", encoding="utf-8")
    (root / "garbage.db").write_bytes(b"this is not SQLite\x00\x01" * 20)
    (root / "bad_sweep").mkdir()
    (root / "bad_sweep" / "sweep.csv").write_text("file,frequency_hz\nx.txt,20\n", encoding="utf-8")
    (root / "missing_file").mkdir()
    (root / "missing_file" / "sweep.csv").write_text(
        "file,frequency_hz,command_pct,valves\nnot_there.txt,20,100,single\n", encoding="utf-8")
    runs = []
    for valves, amp in (("single", 0.5e-3), ("dual", 0.9e-3)):
        n = int(run_duration_s(20.0, 8) * 2560) + 1
        t = np.arange(n) / 2560
        a = -((2 * np.pi * 20) ** 2) * amp * np.sin(2 * np.pi * 20 * t)
        runs.append(SweepRun(f"{valves}.txt", 20.0, 100.0, valves, 8, ExportRecord("acceleration", "m/s²", 2560.0, a)))
    write_sweep(root / "good_sweep", runs)
    old = os.getcwd()
    os.chdir(root)
    saved = {k: os.environ.pop(k) for k in ("RIG_API_TOKEN", "RIG_CONFIG") if k in os.environ}
    try:
        yield root
    finally:
        os.chdir(old)
        os.environ.update(saved)


GARBAGE = st.one_of(
    st.sampled_from(["", " ", "x", "-", "-1", "0", "nan", "inf", "-inf", "1e309", "ä", "9" * 30, "0x10",
                     "=", "a=b", "tau=", "tau=x", "tau=-1", "g2=nan", "/nonexistent/x", "empty", "1,5"]),
    st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=8),
)
NUMBER = st.one_of(st.integers(-5, 300).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr), GARBAGE)
BAD_CONFIG = st.sampled_from(["/nonexistent/rig.toml", "empty", "not_toml.toml", "bad_physics.toml", "unknown_key.toml"])
CONFIG = st.one_of(BAD_CONFIG, st.just("bad_service.toml"), GARBAGE)
FOLDER = st.sampled_from(["empty", "bad_sweep", "missing_file", "garbage.db", "/nonexistent", "good_sweep"])
BAD_FOLDER = st.sampled_from(["empty", "bad_sweep", "missing_file", "garbage.db", "/nonexistent"])
PORT = st.one_of(st.integers(-70000, 140000).map(str), GARBAGE)
BAD_PORT = st.one_of(st.sampled_from(["0", "-1", "65536", "70000", "99999999999", "x", ""]),
                     st.integers(65536, 10**6).map(str))
EFFECT = st.one_of(st.sampled_from(["tau=0.002", "g2=0.9", "x_d=1e-5", "zeta=0.5", "nope=1", "tau=-0.1"]), GARBAGE)
SHORT_TOKEN = st.text(alphabet=st.characters(min_codepoint=48, max_codepoint=122), min_size=1, max_size=7)


def options(**spec) -> st.SearchStrategy[list[str]]:
    """A random subset of ``spec``'s options in random order; a value None means a flag."""

    def one(name):
        value = spec[name]
        return st.just([name]) if value is None else value.map(lambda v: [name, v])

    return st.lists(st.sampled_from(sorted(spec)), unique=True, max_size=len(spec)).flatmap(
        lambda names: st.permutations(names).flatmap(
            lambda perm: st.tuples(*[one(n) for n in perm]).map(lambda parts: [a for p in parts for a in p])))


def forced(name: str, value: st.SearchStrategy, rest: st.SearchStrategy) -> st.SearchStrategy[list[str]]:
    """``rest`` with ``name VALUE`` always present (and last, so it wins over a drawn one)."""
    return st.tuples(rest, value).map(lambda t: t[0] + [name, t[1]])


SIMULATE = options(**{
    "--frequency": st.one_of(st.sampled_from(["20", "50", "7.3", "15"]), NUMBER),
    "--command": st.one_of(st.sampled_from(["20", "100"]), NUMBER),
    "--valves": st.one_of(st.sampled_from(["single", "dual", "ideal"]), GARBAGE),
    "--periods": st.one_of(st.sampled_from(["5", "6", "4", "0", "201", "1000000000"]), NUMBER),
    "--set": st.one_of(EFFECT, st.sampled_from(["mass=1e-30", "valve_gain=1e9", "stroke=0"])),
    "--config": CONFIG, "--json": None,
})
COMMAND_LINES = st.one_of(
    st.lists(GARBAGE, max_size=4),
    st.sampled_from([["--version"], ["--help"], ["bogus"], ["simulate", "--help"], ["demo", "-h"]]),
    SIMULATE.map(lambda a: ["simulate", *a]),
    forced("--config", BAD_CONFIG, options(**{"--json": None, "--plot": GARBAGE, "--set": EFFECT})).map(
        lambda a: ["paper", *a]),
    st.tuples(FOLDER, options(**{"--config": CONFIG, "--require-complete": None})).map(
        lambda t: ["import", t[0], *t[1]]),
    st.tuples(NUMBER, st.one_of(GARBAGE, st.just("empty")),
              options(**{"--db": st.one_of(st.sampled_from(["garbage.db", "/nonexistent.db", "empty"]), GARBAGE)})).map(
        lambda t: ["export", t[0], t[1], *t[2]]),
    st.tuples(BAD_FOLDER, options(**{"--json": None, "--report": GARBAGE, "--config": CONFIG,
                                     "--cause": st.one_of(st.sampled_from(["leakage", "nope"]), GARBAGE)})).map(
        lambda t: ["diagnose", t[0], *t[1]]),
    forced("--port", BAD_PORT, options(**{"--host": GARBAGE, "--export-dir": GARBAGE, "--effect": EFFECT,
                                          "--time-scale": NUMBER, "--seed": NUMBER})).map(lambda a: ["emulator", *a]),
    options(**{"--config": CONFIG, "--host": GARBAGE, "--port": PORT, "--db": GARBAGE, "--export-dir": GARBAGE,
               "--plc": st.one_of(st.sampled_from(["127.0.0.1:102", "x:99999", "host", ":1"]), GARBAGE)}).map(
        lambda a: ["serve", *a]),
    forced("--token", SHORT_TOKEN, options(**{
        "--fast": None, "--host": GARBAGE, "--port": PORT, "--plc-port": PORT, "--data": st.just("demo_data"),
        "--effect": EFFECT, "--seed": NUMBER, "--config": CONFIG})).map(lambda a: ["demo", *a]),
)


def run_cli(argv: list[str]) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(argv=COMMAND_LINES)
def test_any_command_line_exits_0_or_2_without_a_traceback(place, argv):
    rc, err = run_cli(argv)
    assert "Traceback" not in err, (argv, err)
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        assert ERROR_LINE.search(err) or err.lstrip().startswith("usage: rig"), (argv, err)
    assert not (place / "demo_data").exists(), "a refused demo left files behind"


@pytest.mark.parametrize("argv,needle", [
    (["demo", "--fast", "--token", "T"], "rig demo: error: the API token is not usable: it has 1 characters; 8 to 200 are allowed"),
    (["demo", "--fast", "--token", "abcdefgh", "--port", "70000"], "rig demo: error: --port 70000"),
    (["demo", "--fast", "--token", "abcdefgh", "--seed", "-1"], "rig demo: error: --seed -1"),
    (["serve", "--port", "0"], "rig serve: error: --port 0"),
    (["serve", "--plc", "host:99999"], "rig serve: error: --plc 'host:99999': port 99999"),
    (["serve", "--config", "bad_service.toml"], "bad_service.toml: [service] port = 70000"),
    (["emulator", "--time-scale", "nan"], "rig emulator: error: --time-scale nan"),
    (["simulate", "--frequency", "20", "--command", "50", "--periods", "1000000000"], "--periods 1000000000 must be 5..200"),
])
def test_known_bad_arguments_name_the_argument(place, argv, needle):
    rc, err = run_cli(argv)
    assert rc == 2 and needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_a_bug_is_reported_as_one_and_its_traceback_kept(place, monkeypatch):
    import rig.model.cli

    def broken(args):
        raise ZeroDivisionError("a deliberate bug")

    monkeypatch.setattr(rig.model.cli, "cmd_simulate", broken)
    monkeypatch.setenv("TMPDIR", str(place))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    rc, err = run_cli(["simulate", "--frequency", "20", "--command", "50"])
    assert rc == EXIT_INTERNAL
    lines = err.strip().splitlines()
    assert lines[0] == "rig simulate: internal error: ZeroDivisionError: a deliberate bug"
    assert "this is a bug in rig" in lines[1] and "Traceback" not in err
    saved = re.search(r"the traceback in (\S+)", lines[1]).group(1)
    text = open(saved, encoding="utf-8").read()
    assert "Traceback" in text and "a deliberate bug" in text
