"""What a person at the emulated rig can do, typed one action a line on ``rig emulator``'s stdin.

On a real rig, commissioning (docs/commissioning.md) asks the operator to press an e-stop button
and to release it again; these lines are those hands for the emulator, so that ``rig commission``
can be practised against it from a second terminal.

``apply`` is the whole vocabulary (pure: it only sets the emulator's inputs); ``read_actions`` is
the loop over a stream, which stops quietly at its end or when it cannot be read.
"""

from __future__ import annotations

import sys
import threading
from typing import BinaryIO, Callable, Protocol

from rig.plc import interface as I


class Rig(Protocol):
    """The part of ``rig.sim.emulator.EmulatedPlc`` a person's hands reach."""

    estop_chain_open: bool
    end_stop_open: bool

    def set_cpu_mode(self, mode: str) -> None: ...

    def status(self) -> I.StatusBlock: ...


class UnknownAction(ValueError):
    pass


# line -> (what it does, for help)
ACTIONS = {
    "chain open": "open the hardwired e-stop chain (I0.2), as pressing an e-stop button does",
    "chain close": "close the e-stop chain again (release the button)",
    "endstop open": "force the + limit switch (I0.0) open, as a piston on it would",
    "endstop close": "let the + limit switch close again",
    "mode stop": "turn the CPU's mode switch to STOP",
    "mode run": "turn the CPU's mode switch back to RUN",
    "status": "print the PLC's state, fault, valve enable, outputs and these inputs",
    "help": "list these actions",
}


def help_text() -> str:
    width = max(map(len, ACTIONS))
    return "\n".join(["operator actions, one a line on stdin:"]
                     + [f"  {name:<{width}}  {what}" for name, what in ACTIONS.items()])


def apply(rig: Rig, line: str) -> str | None:
    """Do what ``line`` asks of the rig; return what to tell the person (None: a blank line).

    Words are matched case-insensitively and whatever the spacing; an unknown line raises
    ``UnknownAction`` with a message naming the line and the known actions."""
    words = " ".join(line.split()).lower()
    if not words or words.startswith("#"):
        return None
    if words == "chain open":
        rig.estop_chain_open = True
        return "e-stop chain OPEN (I0.2 low)"
    if words == "chain close":
        rig.estop_chain_open = False
        return "e-stop chain closed (I0.2 high)"
    if words == "endstop open":
        rig.end_stop_open = True
        return "+ limit switch forced OPEN (I0.0 low)"
    if words == "endstop close":
        rig.end_stop_open = False
        return "+ limit switch closed (I0.0 high, unless the piston is on it)"
    if words in ("mode stop", "mode run"):
        rig.set_cpu_mode(words.split()[1].upper())
        return f"CPU mode switch at {words.split()[1].upper()}"
    if words == "status":
        st = rig.status()
        return (f"state {st.state.name}, fault {I.FAULT_TEXT.get(st.fault, str(st.fault))}, "
                f"enable {'on' if st.enable else 'off'}, outputs {st.out1}, {st.out2}; "
                f"e-stop chain {'OPEN' if rig.estop_chain_open else 'closed'}, "
                f"+ limit switch {'forced OPEN' if rig.end_stop_open else 'not forced'}")
    if words == "help":
        return help_text()
    raise UnknownAction(f"unknown operator action {line.strip()!r}; known: {', '.join(ACTIONS)}")


def read_actions(rig: Rig, stream: BinaryIO, say: Callable[[str], None], complain: Callable[[str], None]) -> None:
    """Apply each line of ``stream`` until its end; a stream that cannot be read (closed, a terminal
    this process may not read from) ends it too, and the emulator runs on without its operator."""
    while True:
        try:
            raw = stream.readline()
        except (OSError, ValueError):  # EIO from a terminal of another process group, a closed stream
            return
        if not raw:
            return
        line = raw.decode("utf-8", errors="replace")
        try:
            answer = apply(rig, line)
        except UnknownAction as err:
            complain(str(err))
            continue
        except (ValueError, RuntimeError) as err:  # the emulator refused (it is stopping)
            complain(f"{line.strip()!r}: {err}")
            continue
        if answer is not None:
            say(answer)


def start_reader(rig: Rig, prog: str = "rig emulator") -> threading.Thread | None:
    """Read operator actions from this process's stdin in a daemon thread (None: there is no stdin
    to read, or it is the terminal of a shell that runs this process in the background)."""
    import os
    import signal

    stdin = sys.stdin
    buffer = getattr(stdin, "buffer", None)
    if stdin is None or buffer is None:
        return None
    try:
        fd = stdin.fileno()
        if os.isatty(fd) and os.tcgetpgrp(fd) != os.getpgrp():
            return None  # `rig emulator &`: reading the terminal would stop the whole process (SIGTTIN)
    except (OSError, ValueError):
        return None
    if hasattr(signal, "SIGTTIN") and threading.current_thread() is threading.main_thread():
        # put in the background later (Ctrl-Z, bg): a read then fails (EIO) and ends the reader,
        # instead of the kernel stopping the emulated CPU and with it its cycles
        signal.signal(signal.SIGTTIN, signal.SIG_IGN)

    def say(text: str) -> None:
        print(f"{prog}: {text}", flush=True)

    def complain(text: str) -> None:
        print(f"{prog}: {text}", file=sys.stderr, flush=True)

    thread = threading.Thread(target=read_actions, args=(rig, buffer, say, complain),
                              name="operator-stdin", daemon=True)
    thread.start()
    return thread
