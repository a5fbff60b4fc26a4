"""Practising commissioning as docs/commissioning.md's recipe has it: `rig emulator` in one process,
`rig commission --yes` in another, and a person typing `chain open` / `chain close` on the emulator's
stdin when the commissioning asks for it.

Both tests hold the rig's own e-stop and watchdog limits (`rig commission` has no others), so they
are serial: decided alone, not under the suite's own load."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rig.plc import interface as I
from tests.stack import free_port

pytestmark = [pytest.mark.timeout(240), pytest.mark.serial]

RIG = Path(sys.executable).with_name("rig")


class Emulator:
    """`rig emulator` as a subprocess with a pipe on its stdin: the operator's keyboard."""

    def __init__(self, tmp_path: Path, *args: str):
        self.port = free_port()
        self.exports = tmp_path / "exports"
        self.proc = subprocess.Popen([str(RIG), "emulator", "--port", str(self.port), "--export-dir", str(self.exports),
                                      *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=tmp_path)
        self.out: list[str] = []
        self.err: list[str] = []
        self._threads = [threading.Thread(target=self._drain, args=(s, lines), daemon=True)
                         for s, lines in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()
        deadline = time.monotonic() + 60
        while not any("CPU 314 on" in line for line in self.out):
            assert self.proc.poll() is None and time.monotonic() < deadline, (self.out, self.err)
            time.sleep(0.05)

    @staticmethod
    def _drain(stream, lines: list[str]) -> None:
        for line in stream:
            lines.append(line)

    def type(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(20)
        for t in self._threads:
            t.join(5)


def practise(tmp_path: Path, *emulator_args: str) -> tuple[subprocess.CompletedProcess, Emulator, list[str]]:
    """Run `rig commission --yes` against `rig emulator`; type the chain actions when it prompts for them."""
    emu = Emulator(tmp_path, *emulator_args)
    typed: list[str] = []
    try:
        com = subprocess.Popen([str(RIG), "commission", "--plc", f"127.0.0.1:{emu.port}", "--export-dir",
                                str(emu.exports), "--yes", "--json", "--database", str(tmp_path / "rig.db")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        stderr: list[str] = []

        def operator() -> None:  # reads the prompts as the person does, and acts on the emulator
            assert com.stderr is not None
            for line in com.stderr:
                stderr.append(line)
                if line.startswith("[--yes] OPEN the e-stop chain"):
                    typed.append("chain open")
                    emu.type("chain open")
                elif line.startswith("[--yes] CLOSE the e-stop chain"):
                    typed.append("chain close")
                    emu.type("chain close")

        person = threading.Thread(target=operator, daemon=True)
        person.start()
        stdout = com.stdout.read() if com.stdout else ""
        com.wait(200)
        person.join(10)
    finally:
        emu.close()
    return subprocess.CompletedProcess(com.args, com.returncode, stdout, "".join(stderr)), emu, typed


def test_commissioning_passes_every_stage_against_rig_emulator_with_a_person_at_the_chain(tmp_path):
    out, emu, typed = practise(tmp_path)
    assert out.returncode == 0, (out.stderr, out.stdout)
    report = json.loads(out.stdout)
    assert report["passed"] is True
    assert [s["name"] for s in report["stages"]] == ["connection", "program", "watchdog", "estop", "chain",
                                                     "valves", "homing"]
    assert all(s["passed"] is True for s in report["stages"]), report
    chain = next(s for s in report["stages"] if s["name"] == "chain")["figures"]
    assert chain["enable_while_running"] is True and chain["enable_after"] is False
    assert chain["fault"] == I.FAULT_TEXT[I.Fault.ESTOP_CHAIN] and chain["reset_refused_while_open"] is True
    # every prompt --yes answered reached the operator, the chain's among them, and the person acted on it
    assert "[--yes] OPEN the e-stop chain now" in out.stderr and "-> yes" in out.stderr
    assert out.stderr.count("[--yes] Stage ") == 4  # watchdog, chain, valves, homing move the piston
    assert typed == ["chain open", "chain close"]
    said = "".join(emu.out)
    assert "e-stop chain OPEN" in said and "e-stop chain closed" in said
    assert "Traceback" not in "".join(emu.err) + out.stderr


def test_commissioning_against_rig_emulator_finds_and_names_an_inverted_valve_2(tmp_path):
    out, _, typed = practise(tmp_path, "--wiring", "valve2_inverted")
    assert out.returncode == 1, (out.stderr, out.stdout)
    stages = {s["name"]: s for s in json.loads(out.stdout)["stages"]}
    assert all(stages[n]["passed"] is True for n in ("connection", "program", "watchdog", "estop", "chain"))
    assert stages["valves"]["passed"] is False and "valve 2 is inverted" in stages["valves"]["reason"]
    assert stages["homing"]["passed"] is None  # it stops at the first failure
    assert typed == ["chain open", "chain close"]
    assert "Traceback" not in out.stderr
