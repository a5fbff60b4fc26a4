"""What the migration scripts share: the file's mark and the CHECK constraint of an enum."""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum

# "RIG1": marks the file as a rig store (PRAGMA application_id).
APPLICATION_ID = 0x52494731


def check_in(column: str, values: Iterable[Enum | str]) -> str:
    """``CHECK (column IN ('a', 'b'))`` for the values of an enum: the schema's constraint and the
    code's enum cannot drift apart. (The text is the same as the hand-written one of schema v1,
    so the released migration is unchanged.)"""
    return f"CHECK ({column} IN ({', '.join(repr(str(v.value if isinstance(v, Enum) else v)) for v in values)}))"
