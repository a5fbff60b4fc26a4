"""Faults of a real installation that the emulator can be given, kept apart from physics.

These are wiring and configuration mistakes, not effects of the rig: the model (``rig/model``) and
the diagnosis never see them. ``rig commission`` must find each at the stage where it belongs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rig.plc import interface as I


@dataclass(frozen=True)
class Wiring:
    swap_channels: bool = False  # SM332 channel 0 drives valve 2 and channel 1 valve 1
    valve2_inverted: bool = False  # valve 2's coil wired the other way round
    sensor_sign: float = 1.0  # -1: the accelerometer is mounted the other way round
    sensor_scale: float = 1.0  # the VIBXPERT's sensitivity setting is off by this factor
    db_sizes: dict[int, int | None] = field(default_factory=dict)  # DB number -> served size (None: missing)
    program_version: int | None = None  # the CPU runs another version of the program
    pdu_bytes: int = I.CPU_PDU_BYTES  # another CPU negotiates another PDU
    dead_heartbeat: bool = False  # the program never sees the heartbeat change (a wrong DB address in it)
    chain_jumpered: bool = False  # the e-stop chain input I0.2 bridged to 24 V: the PLC never sees the chain open
    enable_bypassed: bool = False  # the valve amplifiers powered without the enable output Q4.2

    def valves(self, out1, out2):
        """What the two physical valves get from the SM332's channel 0 and 1."""
        v1, v2 = (out2, out1) if self.swap_channels else (out1, out2)
        return v1, (-v2 if self.valve2_inverted else v2)

    @property
    def sensor_factor(self) -> float:
        return float(self.sensor_sign) * float(self.sensor_scale)


HEALTHY = Wiring()

# The named faults of the issue, for tests and for `rig emulator --wiring NAME`
FAULTS = {
    "swapped_channels": Wiring(swap_channels=True),
    "valve2_inverted": Wiring(valve2_inverted=True),
    "sensor_inverted": Wiring(sensor_sign=-1.0),
    "sensor_misscaled": Wiring(sensor_scale=1.5),
    "db101_missing": Wiring(db_sizes={I.DB_WAVEFORM: None}),
    "db100_wrong_size": Wiring(db_sizes={I.DB_CONTROL: 40}),
    "other_version": Wiring(program_version=I.PROGRAM_VERSION + 1),
    "other_pdu": Wiring(pdu_bytes=480),
    "dead_heartbeat": Wiring(dead_heartbeat=True),
    "chain_jumpered": Wiring(chain_jumpered=True),
}
