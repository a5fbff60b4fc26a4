"""What keeps a run from starting, and who may clear it (docs/plc-interface.md, "Who clears a fault").

An e-stop and every fault a person must look at are cleared only by a person's reset (``reset()``:
``POST /api/reset``, the dashboard's Reset button). A start, a resume, a confirmation sweep and
the runner's recovery after a failed point never clear them. The recovery may clear only
``interface.HOST_CLEARABLE_FAULTS`` and an e-stop this host wrote itself on its safety path
(``PlcClient.outputs_zero``), and it names what it cleared.

``hold_of`` is pure: it reads a status block, the control DB's e-stop request words, and what
the client knows of the e-stop it wrote; the client (``PlcClient.hold``) feeds it.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.plc import interface as I
from rig.plc.interface import Fault, State, StatusBlock

PERSON_RESET = "only a person's reset clears it (POST /api/reset or the dashboard's Reset button)"


@dataclass(frozen=True)
class Hold:
    """Why no run may start now. ``person``: only a person's reset clears it; else the host's
    recovery may (``cleared`` names what it would clear)."""

    reason: str
    person: bool
    cleared: str


def _fault_name(fault) -> str:
    return fault.name.lower() if isinstance(fault, Fault) else f"code {fault}"


def hold_of(st: StatusBlock, estop_word: int, estop_bit: bool, own_estop: str | None) -> Hold | None:
    """What the PLC reports that keeps a run from starting, or None.

    ``estop_word``: DB100.Estop as read; ``estop_bit``: DB100.Command bit 2 (an HMI's or a VAT
    table's e-stop; this host never sets it); ``own_estop``: the reason of an e-stop this host
    wrote itself on its safety path, when no person's e-stop came since the last reset (None
    otherwise). An e-stop the host cannot prove its own is a person's."""
    requested = estop_word != 0 or estop_bit or st.estop_active
    if st.state != State.FAULT and not requested:
        return None
    person = False
    parts: list[str] = []
    cleared: list[str] = []
    if requested or st.fault == Fault.ESTOP:
        if own_estop is not None and not estop_bit:
            parts.append(f"e-stopped by this host itself ({own_estop})")
            cleared.append(f"this host's own e-stop ({own_estop})")
        else:
            person = True
            parts.append("e-stopped" + (" (Command bit 2: an HMI or a VAT table)" if estop_bit else ""))
    fault = st.fault
    if st.state == State.FAULT and fault not in (Fault.NONE, Fault.ESTOP):
        text = I.FAULT_TEXT.get(fault, "a fault this host does not know")
        parts.append(f"in fault {_fault_name(fault)}: {text}")
        if fault in I.HOST_CLEARABLE_FAULTS:
            cleared.append(f"fault {_fault_name(fault)}")
        else:
            person = True
    elif st.state == State.FAULT and fault == Fault.NONE and not parts:
        person = True  # a FAULT state without a code: not this program's behaviour; a person looks
        parts.append("in its FAULT state without a fault code")
    if st.watchdog_tripped and fault != Fault.WATCHDOG:
        person = True
        parts.append("its watchdog tripped")
    reason = "the PLC is " + "; ".join(parts)
    if person:
        reason += f"; {PERSON_RESET}"
    return Hold(reason, person, ", ".join(cleared))
