"""An S7-SCL front end for STEP 7 V5.x sources: the parser (``parser``, grammar ``scl.lark``) and
the checker (``check``) behind ``rig plc check``. It refuses what STEP 7 would refuse in the
constructs it knows; it is no substitute for compiling in STEP 7 before a source goes onto a CPU."""

from rig.plc.scl.check import Problem, check_text
from rig.plc.scl.parser import SclSyntaxError, parse

__all__ = ["Problem", "SclSyntaxError", "check_text", "parse"]
