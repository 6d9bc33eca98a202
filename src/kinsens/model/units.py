"""Physical quantities: ``"value unit"`` strings read with pint, stored in SI.

The text is split by a strict pattern (a decimal number, then a product or
quotient of unit names) before pint sees the unit part, so no expression of
arbitrary shape (``2**2**2**99 m``) is ever evaluated.
"""

from __future__ import annotations

import math
import re
from functools import lru_cache
from typing import Literal

import pint

from kinsens.core.errors import ChainError

__all__ = ["registry", "parse_quantity", "Dimension", "format_quantity"]

Dimension = Literal["length", "angle"]

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d{1,3})?"
_UNIT_NAME = r"[A-Za-zµμΩ°][A-Za-z0-9_µμ]{0,30}"
_QUANTITY = re.compile(
    rf"\s*(?P<value>{_NUMBER})\s*(?P<unit>{_UNIT_NAME}(?:\s*[*/]\s*{_UNIT_NAME}){{0,3}})?\s*\Z"
)
MAX_LENGTH = 64


@lru_cache(maxsize=1)
def registry() -> pint.UnitRegistry:
    """The process-wide pint unit registry."""
    return pint.UnitRegistry()


def parse_quantity(
    text: object,
    dimension: Dimension,
    *,
    file: str | None = None,
    where: str | None = None,
) -> float:
    """Read a quantity and return its value in SI (metres or radians).

    Parameters
    ----------
    text : str
        ``"value unit"``, e.g. ``"3 um"``, ``"113 urad"``, ``"-45 deg"``.  A
        bare ``"0"`` (or the number 0) is accepted for either dimension.
    dimension : {"length", "angle"}
        The dimension the quantity must have.
    file, where : str, optional
        Used in error messages.

    Returns
    -------
    float
        The value in metres (length) or radians (angle).

    Raises
    ------
    ChainError
        For text that is not ``"value unit"``, an unknown unit, a unit of the
        wrong dimension or a value that is not finite.
    """

    def fail(msg: str) -> ChainError:
        return ChainError(msg, file, where)

    if isinstance(text, (int, float)) and not isinstance(text, bool) and text == 0:
        return 0.0
    if not isinstance(text, str):
        raise fail(f'expected a quantity string like "3 um", got {type(text).__name__}')
    if len(text) > MAX_LENGTH:
        raise fail(f"quantity longer than {MAX_LENGTH} characters")
    match = _QUANTITY.match(text)
    if match is None:
        raise fail(f'not a quantity of the form "value unit": {text!r}')
    value = float(match["value"])
    if not math.isfinite(value):
        raise fail(f"value is not finite: {text!r}")
    unit_text = match["unit"]
    if unit_text is None:
        if value == 0.0:
            return 0.0
        raise fail(f"quantity {text!r} has no unit (expected {'an angle' if dimension == 'angle' else 'a length'})")
    ureg = registry()
    try:
        unit = ureg.parse_units(unit_text)
    except (pint.errors.PintError, AttributeError, ValueError, TypeError, KeyError):
        raise fail(f"unknown unit {unit_text!r}") from None
    except Exception:  # pint raises assorted errors on odd unit text
        raise fail(f"unknown unit {unit_text!r}") from None
    quantity = ureg.Quantity(value, unit)
    # the unit must reduce to exactly metre or exactly radian: pint treats the
    # radian as dimensionless, so a dimensionality test alone would take
    # "3 m*rad" for a length
    _, root = ureg.get_root_units(unit)
    root_units = dict(root._units)
    if dimension == "length":
        if root_units != {"meter": 1} or quantity.dimensionality != ureg.meter.dimensionality:
            raise fail(f"{text!r} is not a length")
        si = quantity.to(ureg.meter).magnitude
    else:
        if root_units != {"radian": 1} or not quantity.dimensionless:
            raise fail(f"{text!r} is not an angle")
        si = quantity.to(ureg.radian).magnitude
    si = float(si)
    if not math.isfinite(si):
        raise fail(f"value is not finite: {text!r}")
    return si


def format_quantity(value: float, dimension: Dimension) -> str:
    """Format an SI value as a quantity string that :func:`parse_quantity` reads back."""
    unit = "m" if dimension == "length" else "rad"
    return f"{value!r} {unit}"
