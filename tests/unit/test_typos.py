"""Typos that point at the typo (rig/suggest.py): a mistyped option or subcommand of `rig`, and a
mistyped field of a request body."""

from __future__ import annotations

import contextlib
import io

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from rig.api.errors import install_error_handlers
from rig.api.model_versions import StartRequest
from rig.cli import build_parser, main
from rig.protocol.request import SweepRequest
from rig.suggest import close_match, did_you_mean


def run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()


def test_the_closest_name_or_none():
    assert close_match("--frequncy", ["--frequency", "--command", "--periods"]) == "--frequency"
    assert close_match("--zzzz", ["--frequency", "--command"]) is None
    assert did_you_mean("frequency_hz", SweepRequest.model_fields) == "; did you mean frequencies_hz?"
    assert did_you_mean("nothing_like_it", SweepRequest.model_fields) == ""


@pytest.mark.parametrize("argv,line", [
    (["simulate", "--frequncy", "20"], "rig simulate: error: unrecognized argument --frequncy; did you mean --frequency?"),
    (["simulate", "--frequency", "20", "--comand=50"], "rig simulate: error: unrecognized argument --comand; did you mean --command?"),
    (["study", "envelope", "--varry", "zeta=0.1:0.3:2"], "rig study envelope: error: unrecognized argument --varry; did you mean --vary?"),
    (["diagnose", "--sumary", "x.csv"], "rig diagnose: error: unrecognized argument --sumary; did you mean --summary?"),
])
def test_a_mistyped_option_is_named_with_the_option_meant(argv, line):
    rc, err = run_cli(argv)
    assert rc == 2 and err.strip().splitlines()[-1] == line, err


def test_a_mistyped_subcommand_or_choice_is_named_with_the_one_meant():
    rc, err = run_cli(["simulat", "--frequency", "20"])
    assert rc == 2 and err.strip().endswith("did you mean simulate?"), err
    rc, err = run_cli(["simulate", "--frequency", "20", "--command", "50", "--valves", "dul"])
    assert rc == 2 and err.strip().endswith("did you mean dual?"), err


def test_what_is_no_typo_gets_no_guess():
    rc, err = run_cli(["simulate", "--frequency", "20", "--command", "50", "--qqqqqqqq"])
    assert rc == 2 and err.strip().endswith("rig simulate: error: unrecognized arguments: --qqqqqqqq"), err
    args = build_parser().parse_args(["simulate", "--freq", "20", "--comm", "50"])  # argparse's abbreviations stay
    assert (args.frequency, args.command) == (20.0, 50.0)


@pytest.mark.parametrize("model", [SweepRequest, StartRequest])  # StartRequest: what POST /api/sweeps takes
def test_a_mistyped_field_of_a_request_body_is_named_with_the_field_meant(model):
    app = FastAPI()
    install_error_handlers(app, lambda err: 422)

    def start(req) -> dict:
        return {}

    start.__annotations__ = {"req": model, "return": dict}  # the body's model, as rig.api.app's route has it
    app.post("/api/sweeps")(start)

    with TestClient(app) as client:
        r = client.post("/api/sweeps", json={"frequency_hz": [20], "commands_pct": [50]})
    assert r.status_code == 422
    assert r.json()["detail"].startswith("unknown field frequency_hz; did you mean frequencies_hz?"), r.json()
    with TestClient(app) as client:
        r = client.post("/api/sweeps", json={"frequencies_hz": [20], "commands_pct": [50], "zzzzzz": 1})
    assert r.status_code == 422 and r.json()["detail"] == "unknown field zzzzzz", r.json()
