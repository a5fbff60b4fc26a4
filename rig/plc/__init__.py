"""The S7-300 PLC client (docs/plc-interface.md).

The names below load their module on first use (PEP 562), as rig.model's do: a process that needs
only the PLC's error kinds or its data-block layout (the API process, through the channel's
refusals) does not load python-snap7; the rig process is the only PLC client.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rig.lazy import lazy_names

_EXPORTS = {
    "client": ("PlcClient", "UploadResult", "validate_counts"),
    "errors": ("PlcCommandRejected", "PlcConnectionError", "PlcError", "PlcFault", "PlcProgramMismatch",
               "PlcProtocolError", "PlcRunAborted", "PlcStateError", "PlcStopMode", "PlcTimeout", "PlcValueError",
               "PlcVerifyError"),
    "interface": ("CpuMode", "Fault", "State", "StatusBlock"),
}
__all__ = [  # a literal, for the linters; tests/unit/test_lazy_names.py holds it to _EXPORTS
    "PlcClient", "UploadResult", "validate_counts", "PlcError", "PlcConnectionError", "PlcProgramMismatch", "PlcProtocolError",
    "PlcTimeout", "PlcStopMode", "PlcStateError", "PlcValueError", "PlcVerifyError", "PlcCommandRejected",
    "PlcFault", "PlcRunAborted", "CpuMode", "Fault", "State", "StatusBlock",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _EXPORTS)


if TYPE_CHECKING:
    from rig.plc.client import PlcClient, UploadResult, validate_counts
    from rig.plc.errors import (
        PlcCommandRejected,
        PlcConnectionError,
        PlcError,
        PlcFault,
        PlcProgramMismatch,
        PlcProtocolError,
        PlcRunAborted,
        PlcStateError,
        PlcStopMode,
        PlcTimeout,
        PlcValueError,
        PlcVerifyError,
    )
    from rig.plc.interface import CpuMode, Fault, State, StatusBlock
