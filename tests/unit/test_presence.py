"""The operator's presence (rig.sweep.presence) on a fake clock, and the runner's use of it: the
heartbeat's gate and the e-stop on a lapse. No thread: the monitor's look is called directly."""

from __future__ import annotations

from rig.model.params import load_params
from rig.protocol.request import SweepRequest
from rig.sweep.events import EventBus
from rig.sweep.presence import MAX_CHAINS, Presence
from rig.sweep.runner import SweepRunner


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def presence(timeout=1.0):
    clock, lapses = Clock(), []
    p = Presence(timeout, on_lapse=lambda sid, why: lapses.append((sid, why)), clock=clock, monitor=False)
    return p, clock, lapses


def chain(p):
    status, body = p.message(None)
    assert status == 200 and body["counted"] is False
    return body["next"]


def test_a_chain_of_valid_messages_holds_an_armed_sweep_and_its_end_lapses_once():
    p, clock, lapses = presence()
    nonce = chain(p)
    p.arm(7)
    for _ in range(20):
        clock.t += 0.9
        status, body = p.message(nonce)
        assert status == 200 and body["counted"] is True and body["armed_sweep"] == 7
        nonce = body["next"]
        p.check()
        assert p.alive()
    assert lapses == []
    clock.t += 1.0
    p.check()
    assert p.alive() and lapses == []  # exactly the bound: still present
    clock.t += 0.01
    assert not p.alive()
    p.check()
    p.check()
    assert len(lapses) == 1 and lapses[0][0] == 7
    assert "operator presence lost" in lapses[0][1] and "1.01 s" in lapses[0][1]
    # a message after the lapse brings nothing back: its nonce is stale, and a fresh chain's too late
    assert p.message(nonce)[1]["refused"] == "stale"
    status, body = p.message(chain(p))
    assert status == 409 and body["refused"] == "lapsed" and not p.alive()
    p.disarm(7)
    assert p.alive() and p.lapse_reason() is None


def test_the_start_counts_as_presence_and_nothing_else_without_a_valid_nonce():
    p, clock, lapses = presence()
    p.arm(3)
    clock.t += 0.5
    assert p.message(None)[1]["counted"] is False  # a chain's start refreshes nothing
    assert p.message("never-issued")[0] == 409
    clock.t += 0.6
    p.check()
    assert [sid for sid, _ in lapses] == [3]


def test_a_replayed_message_is_refused_and_named():
    p, clock, _ = presence()
    nonce = chain(p)
    assert p.message(nonce)[0] == 200
    status, body = p.message(nonce)
    assert status == 409 and body["refused"] == "replayed" and body["next"]
    assert p.refused["replayed"] == 1


def test_a_stale_message_is_refused_though_its_nonce_was_never_used():
    """A message that waited in a queue longer than the bound (a flood's backlog) keeps nothing running."""
    p, clock, lapses = presence()
    nonce = chain(p)
    p.arm(5)
    clock.t += 0.9
    fresh = p.message(chain(p))  # another dashboard keeps going meanwhile
    assert fresh[0] == 200
    clock.t += 0.2  # the first chain's nonce is 1.1 s old now
    status, body = p.message(nonce)
    assert status == 409 and body["refused"] == "stale", body
    # also when another message's expiry sweep took it out first
    n2 = chain(p)
    clock.t += 1.5
    p.message(None)
    assert p.message(n2)[1]["refused"] == "stale"


def test_leave_ends_a_chain_and_the_lapse_says_why():
    p, clock, lapses = presence()
    nonce = chain(p)
    p.arm(9)
    status, body = p.message(nonce, leave="hidden")
    assert status == 200 and body["left"] == "hidden" and "next" not in body
    assert p.message(nonce)[1]["refused"] == "replayed"  # the chain is over
    assert p.message(chain(p), leave="asleep")[0] == 400
    clock.t += 1.2
    p.check()
    assert "hidden" in lapses[0][1]


def test_outstanding_nonces_are_bounded():
    p, clock, _ = presence()
    first = chain(p)
    for _ in range(MAX_CHAINS):
        chain(p)
    assert p.info()["chains"] == MAX_CHAINS
    assert p.message(first)[1]["refused"] == "unknown"


class _Driver:
    def __init__(self):
        self.estops = 0
        self.bound = None

    def bind_lease(self, alive, tick):
        self.bound = alive

    def estop(self):
        self.estops += 1


def test_the_runners_heartbeat_gate_closes_on_a_lapse_and_the_lapse_e_stops_the_active_sweep(monkeypatch):
    driver = _Driver()
    runner = SweepRunner(None, driver, None, None, EventBus(), load_params())
    clock = Clock()
    runner.presence = Presence(1.0, on_lapse=runner._presence_lapsed, clock=clock, monitor=False)
    assert driver.bound() is True  # no sweep: the gate is open
    runner.presence.arm(4)
    assert driver.bound() is True
    clock.t += 1.5
    assert driver.bound() is False  # no beat: the PLC's watchdog stops the rig even if the e-stop fails
    monkeypatch.setattr(SweepRunner, "active_id", property(lambda self: 4))
    runner.presence.check()
    assert driver.estops == 1
    assert runner._abort.is_set() and runner._abort_reason.startswith("e-stop: operator presence lost")


def test_a_request_is_attended_unless_it_says_unattended():
    assert SweepRequest(frequencies_hz=[20], commands_pct=[40]).unattended is False
    assert SweepRequest(frequencies_hz=[20], commands_pct=[40], unattended=True).unattended is True


def test_a_grid_whose_model_check_would_simulate_too_long_is_refused_at_validation():
    import pytest
    from pydantic import ValidationError

    from rig.protocol.request import MAX_CHECK_SIMULATED_S

    big = {"frequencies_hz": [float(f) for f in range(1, 101)], "commands_pct": [1.0], "periods": 200}
    with pytest.raises(ValidationError, match="simulating 2,075 s of runs"):
        SweepRequest(**big)
    ok = SweepRequest(frequencies_hz=[5.0], commands_pct=[1.0], periods=200)  # a long run at 5 Hz: 80 s
    assert ok.check_simulated_s() == pytest.approx(80.0) and ok.check_simulated_s() < MAX_CHECK_SIMULATED_S
