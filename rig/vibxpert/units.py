"""The units a VIBXPERT export may state (spec measurements.md), one table for parser and writer."""

from __future__ import annotations

from rig.vibxpert.record import STANDARD_GRAVITY

# unit as written -> (quantity, SI value of one unit)
UNITS: dict[str, tuple[str, float]] = {
    "m/s²": ("acceleration", 1.0),
    "m/s^2": ("acceleration", 1.0),
    "m/s2": ("acceleration", 1.0),
    "g": ("acceleration", STANDARD_GRAVITY),
    "m/s": ("velocity", 1.0),
    "mm/s": ("velocity", 1e-3),
    "m": ("displacement", 1.0),
    "mm": ("displacement", 1e-3),
    "µm": ("displacement", 1e-6),  # U+00B5 MICRO SIGN (Windows-1252 0xB5)
    "μm": ("displacement", 1e-6),  # U+03BC GREEK SMALL LETTER MU
    "um": ("displacement", 1e-6),
}

QUANTITIES = ("acceleration", "velocity", "displacement")


def unit_info(unit: str) -> tuple[str, float] | None:
    """(quantity, SI scale) of ``unit`` as written (surrounding blanks ignored), or None if unknown."""
    return UNITS.get(unit.strip())


def units_of(quantity: str) -> list[str]:
    return [u for u, (q, _) in UNITS.items() if q == quantity]
