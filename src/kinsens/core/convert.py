"""Unit conversions of reported figures: one helper for the whole package.

Computing code works in SI (metres, radians); reports, JSON documents, plots
and batch columns use display units.  The paper's units (um for lengths, mdeg
for angles) are the defaults.
"""

from __future__ import annotations

import math
from typing import Literal

__all__ = [
    "RAD_TO_MDEG",
    "M_TO_UM",
    "LENGTH_UNITS",
    "ANGLE_UNITS",
    "to_mdeg",
    "to_um",
    "length_factor",
    "angle_factor",
]

#: Radians to millidegrees.
RAD_TO_MDEG = 180.0 / math.pi * 1e3
#: Metres to micrometres.
M_TO_UM = 1e6

#: Display units of lengths: name -> factor from metres.
LENGTH_UNITS: dict[str, float] = {"um": 1e6, "nm": 1e9, "mm": 1e3}
#: Display units of angles: name -> factor from radians.
ANGLE_UNITS: dict[str, float] = {"mdeg": RAD_TO_MDEG, "urad": 1e6, "arcsec": 180.0 / math.pi * 3600.0}


def to_mdeg(rad: float) -> float:
    """Radians -> millidegrees (``math.degrees(rad) * 1000``)."""
    return math.degrees(rad) * 1000.0


def to_um(m: float) -> float:
    """Metres -> micrometres."""
    return m * M_TO_UM


def length_factor(unit: str) -> float:
    """Factor from metres to the display length *unit* (one of :data:`LENGTH_UNITS`)."""
    return LENGTH_UNITS[unit]


def angle_factor(unit: str) -> float:
    """Factor from radians to the display angle *unit* (one of :data:`ANGLE_UNITS`)."""
    return ANGLE_UNITS[unit]


Dimension = Literal["length", "angle"]
