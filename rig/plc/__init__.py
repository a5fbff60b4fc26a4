"""The S7-300 PLC client (docs/plc-interface.md)."""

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

__all__ = [
    "PlcClient", "UploadResult", "validate_counts", "PlcError", "PlcConnectionError", "PlcProgramMismatch", "PlcProtocolError",
    "PlcTimeout", "PlcStopMode", "PlcStateError", "PlcValueError", "PlcVerifyError", "PlcCommandRejected",
    "PlcFault", "PlcRunAborted", "CpuMode", "Fault", "State", "StatusBlock",
]
