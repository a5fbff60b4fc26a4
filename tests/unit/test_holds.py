"""Who may clear what the PLC reports (rig.plc.holds): only a person's reset clears an e-stop or a
fault a person must look at; the host's recovery clears its own e-stop and a checksum fault, and
names them. The status blocks are built as the PLC program writes them (interface.StatusBlock)."""

from __future__ import annotations

import dataclasses

import pytest

from rig.plc import interface as I
from rig.plc.holds import hold_of
from rig.plc.interface import Fault, State, StatusFlags

IDLE = I.StatusBlock(state=State.IDLE, fault=Fault.NONE, command_ack=0, command_result=I.CommandResult.OK,
                     cycle_count=1, run_id=0, sample_index=0, run_samples=0, checksum1=0, checksum2=0,
                     checksum_length=0, flags=StatusFlags.HEARTBEAT_OK, cpu_mode_word=8, out1=0, out2=0,
                     valve_mask=0, table_length=0, heartbeat_seen=1)


def faulted(fault, flags=StatusFlags.HEARTBEAT_OK):
    return dataclasses.replace(IDLE, state=State.FAULT, fault=fault, flags=flags)


PERSON = [f for f in Fault if f not in (Fault.NONE, Fault.ESTOP) and f not in I.HOST_CLEARABLE_FAULTS]


def test_nothing_latched_holds_nothing():
    assert hold_of(IDLE, 0, False, None) is None
    assert hold_of(dataclasses.replace(IDLE, state=State.DONE), 0, False, "own") is None


@pytest.mark.parametrize("fault", PERSON, ids=lambda f: f.name.lower())
def test_every_fault_a_person_must_look_at_needs_a_person(fault):
    for own in (None, "the host's own timeout"):  # the host's own e-stop beside it changes nothing
        h = hold_of(faulted(fault), 0, False, own)
        assert h is not None and h.person, h
        assert f"fault {fault.name.lower()}" in h.reason and I.FAULT_TEXT[fault] in h.reason
        assert "only a person's reset clears it" in h.reason


def test_an_unknown_fault_code_needs_a_person():
    h = hold_of(faulted(42), 0, False, None)
    assert h.person and "code 42" in h.reason


def test_a_person_s_e_stop_needs_a_person_whether_or_not_the_plc_has_seen_it():
    seen = faulted(Fault.ESTOP, StatusFlags.ESTOP_ACTIVE)
    for st, word in ((seen, 1), (IDLE, 1), (faulted(Fault.ESTOP), 0)):  # latched; written, not seen yet; released
        h = hold_of(st, word, False, None)
        assert h.person and "e-stopped" in h.reason, (st, word)


def test_an_e_stop_by_command_bit_2_is_a_person_s_even_beside_the_host_s_own():
    h = hold_of(faulted(Fault.ESTOP, StatusFlags.ESTOP_ACTIVE), 1, True, "the host's own timeout")
    assert h.person and "Command bit 2" in h.reason


def test_the_host_s_own_e_stop_and_a_checksum_fault_are_the_recovery_s_and_it_names_them():
    h = hold_of(faulted(Fault.ESTOP, StatusFlags.ESTOP_ACTIVE), 1, False, "run 7: no answer within 2 s")
    assert not h.person and h.cleared == "this host's own e-stop (run 7: no answer within 2 s)"
    h = hold_of(faulted(Fault.CHECKSUM), 0, False, None)
    assert not h.person and h.cleared == "fault checksum" and "press" not in h.cleared
    assert I.HOST_CLEARABLE_FAULTS == {Fault.CHECKSUM}


def test_a_tripped_watchdog_flag_needs_a_person_even_under_another_fault():
    h = hold_of(faulted(Fault.CHECKSUM, StatusFlags.WATCHDOG_TRIPPED), 0, False, None)
    assert h.person and "watchdog tripped" in h.reason
