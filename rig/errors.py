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
