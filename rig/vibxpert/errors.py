"""Errors of the VIBXPERT ingest: each names the file, the line and what is wrong."""

from __future__ import annotations

from rig.errors import RigError


class IngestError(RigError, ValueError):
    """Bad input found while reading measured data. ``line`` is 1-based, or None if no line applies."""

    def __init__(self, file: str, line: int | None, message: str):
        self.file = str(file)
        self.line = line
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}, line {self.line}"
        return f"{where}: {self.message}"

    def __reduce__(self):  # keep pickling (multiprocessing, logging handlers) working
        return (type(self), (self.file, self.line, self.message))


class ExportFormatError(IngestError):
    """A VIBXPERT export file (or serial frame) is not a valid record."""


class SweepFolderError(IngestError):
    """A sweep folder or its ``sweep.csv`` is not valid."""

    def __init__(self, file: str, line: int | None, message: str, errors: list[IngestError] | None = None):
        self.errors = list(errors or [])
        super().__init__(file, line, message)

    def __reduce__(self):
        return (type(self), (self.file, self.line, self.message, self.errors))
