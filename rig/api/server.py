"""uvicorn's server for the rig service, which ends the open event streams when it stops.

A ``GET /api/events`` stream never ends by itself, and uvicorn's graceful stop waits for every
open request: `rig serve` with a dashboard open did not stop on SIGTERM or Ctrl-C until the
browser went away (the rig process, which gets the signal too, zeroed the outputs and stopped;
the API process waited). ``RigServer.shutdown`` first closes the bus's listeners, so each stream
returns and its connection closes; the page's EventSource then finds the server gone. The
multi-worker path (rig.api.worker) bounds the same wait with ``timeout_graceful_shutdown``.
"""

from __future__ import annotations

import socket

import uvicorn


class RigServer(uvicorn.Server):
    def __init__(self, config: uvicorn.Config, bus=None):
        super().__init__(config)
        self.bus = bus  # rig.sweep.events.EventBus of the app's RigService
        self.closed_streams = 0

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        if self.bus is not None:
            self.closed_streams = self.bus.close_listeners()
        await super().shutdown(sockets)
