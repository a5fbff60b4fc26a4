"""Exceptions of the PLC client. The sweep layer catches ``PlcError`` (a ``RigError``).

Each one means something different to the caller:

- ``PlcConnectionError``: the link is down or broke mid-call; the client is
  reconnecting in the background. A run in flight is lost (the client
  e-stops it on reconnect, the PLC's watchdog zeroes the outputs meanwhile).
- ``PlcProgramMismatch`` (a ``PlcConnectionError``): the PLC answers, but its
  DB sizes or its program signature are not this program's. Nothing was
  written; the client keeps checking, reading only.
- ``PlcStopMode``: the CPU is in STOP; nothing runs until someone puts it in RUN.
- ``PlcFault``: the PLC is in its FAULT state (e-stop, watchdog, checksum,
  end stop, ...); its outputs are 0. ``reset()`` clears it.
- ``PlcNotReady``: nothing may start now: the PLC is not connected and identified, its CPU is
  in STOP, or it reports an e-stop or a fault (409 at a sweep's start or resume).
- ``PlcResetRequired`` (a ``PlcNotReady``): an e-stop or a fault that only a person's reset
  clears (``reset()``: ``POST /api/reset`` or the dashboard's Reset); a recovery refuses it.
- ``PlcRunAborted``: the run ended before its last sample without a fault (STOP).
- ``PlcCommandRejected``: the PLC refused a command and said why.
- ``PlcVerifyError``: the tables the PLC holds are not the ones sent; nothing starts.
- ``PlcTimeout``: the PLC did not answer in time although the link is up.
- ``PlcStateError``: the call does not fit the current state (e.g. no verified upload).
- ``PlcValueError``: bad input, e.g. a command beyond ±10 V.
- ``PlcProtocolError``: an answer the client cannot interpret (wrong DB layout?).
"""

from __future__ import annotations

from rig.errors import RigError


class PlcError(RigError):
    """Base class of every PLC client error."""


class PlcConnectionError(PlcError, ConnectionError):
    pass


class PlcProgramMismatch(PlcConnectionError):
    def __init__(self, message: str, reason: str = ""):
        super().__init__(message)
        self.reason = reason or message


class PlcProtocolError(PlcError):
    pass


class PlcTimeout(PlcError, TimeoutError):
    pass


class PlcStopMode(PlcError):
    pass


class PlcStateError(PlcError):
    pass


class PlcValueError(PlcError, ValueError):
    pass


class PlcVerifyError(PlcError):
    pass


class PlcCommandRejected(PlcError):
    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class PlcFault(PlcError):
    def __init__(self, message: str, status=None):
        super().__init__(message)
        self.status = status
        self.fault = getattr(status, "fault", None)


class PlcRunAborted(PlcError):
    def __init__(self, message: str, status=None):
        super().__init__(message)
        self.status = status


class PlcNotReady(PlcError):
    """Nothing may start now; the message says why (not connected, STOP, an e-stop, a fault)."""


class PlcResetRequired(PlcNotReady):
    """An e-stop or a fault that only a person's reset clears; the message names it."""
