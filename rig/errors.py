"""Error types shared by the whole package.

Every error that reaches an operator carries a message naming what was wrong
and where; callers catch ``RigError`` to turn it into a clean exit or an HTTP
4xx/5xx without a traceback.
"""


class RigError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(RigError, ValueError):
    """A configuration value is missing, malformed or out of range."""


class TableError(RigError, ValueError):
    """A sweep point cannot be turned into a PLC command table."""


class SimulationError(RigError, RuntimeError):
    """The model run is not a valid result (for example the end stop was reached)."""


class MetricsError(RigError, ValueError):
    """A record cannot be reduced to periodic displacement."""


def not_text(what: str, err: UnicodeDecodeError, expected: str) -> str:
    """The message for a file that is not UTF-8 text where text is expected (a PNG given for a CSV):
    ``what`` names the file (and the option), ``expected`` what should be there."""
    data = err.object
    byte = f"byte {data[err.start]:#04x} at offset {err.start}" if isinstance(data, (bytes, bytearray)) and err.start < len(data) else err.reason
    return f"{what}: not a UTF-8 text file ({byte}); expected {expected}"
