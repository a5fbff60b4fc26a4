"""An S7 stack that is not this project's: python-snap7 2.x's native snap7 (C) server or client.

Run as a subprocess with PYTHONPATH pointing at the 2.x install (``.venv/snap7v2``, made by
``make .venv/.installed``); it must not import ``rig`` or the 3.x library.

    python foreign_s7.py server PORT LAYOUT   # LAYOUT: foreign | wrong-magic | wrong-version | no-db101 | right | mimic
    python foreign_s7.py client PORT          # read our DBs, print them as JSON

The server prints ``ready`` once it listens. Each ``dump`` line on stdin prints one JSON line
with every DB's bytes (hex) and the text of every write event the server logged. EOF stops it.
"""

from __future__ import annotations

import ctypes
import json
import struct
import sys

import snap7
from snap7.type import SrvArea

assert snap7.__version__.startswith("2."), snap7.__version__

MAGIC = 0x45484553
PROGRAM_VERSION = 3  # rig.plc.interface.PROGRAM_VERSION (this script runs without rig; test_plc_identify checks they agree)


def layout(kind: str) -> dict[int, bytearray]:
    if kind == "foreign":  # the server of issue 19: a 10-byte DB100, an 8-byte DB102, no DB101
        return {100: bytearray(range(1, 11)), 102: bytearray(range(101, 109))}
    dbs = {100: bytearray(range(32)), 101: bytearray(8000), 102: bytearray(56)}
    struct.pack_into(">hI", dbs[102], 50, PROGRAM_VERSION, MAGIC)  # the right signature ...
    if kind == "wrong-magic":
        struct.pack_into(">I", dbs[102], 52, 0x12345678)
    elif kind == "wrong-version":
        struct.pack_into(">h", dbs[102], 50, 1)
    elif kind == "no-db101":
        del dbs[101]
    elif kind not in ("right", "mimic"):
        raise SystemExit(f"unknown layout {kind!r}")
    return dbs


def serve(port: int, kind: str) -> None:
    dbs = layout(kind)
    buffers = {n: (ctypes.c_uint8 * len(b)).from_buffer(b) for n, b in dbs.items()}
    events: list[str] = []
    srv = snap7.server.Server(log=False)
    if kind == "mimic":  # a server that copies everything a read can check: layout, signature, a CPU 314's PDU
        srv.set_param(snap7.type.Parameter.PDURequest, 240)
    for n, buf in buffers.items():
        srv.register_area(SrvArea.DB, n, buf)
    srv.set_events_callback(lambda ev: events.append(srv.event_text(ev)))
    srv.start(tcp_port=port)
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() == "dump":
            writes = [e for e in events if "write" in e.lower()]
            print(json.dumps({"dbs": {str(n): bytes(b).hex() for n, b in dbs.items()}, "writes": writes,
                              "events": len(events)}), flush=True)
    srv.stop()
    srv.destroy()


def read_ours(port: int) -> None:
    cli = snap7.client.Client()
    cli.connect("127.0.0.1", 0, 2, port)
    out = {"pdu": cli.get_pdu_length(),
           "db100": bytes(cli.db_read(100, 0, 32)).hex(),
           "db102": bytes(cli.db_read(102, 0, 56)).hex(),
           "db101_head": bytes(cli.db_read(101, 0, 16)).hex()}
    cli.disconnect()
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "server":
        serve(int(sys.argv[2]), sys.argv[3])
    else:
        read_ours(int(sys.argv[2]))
