"""Physical quantities: ``"value unit"`` strings read with pint, stored in SI.

The text is split by a strict pattern (a decimal number, then a product or
quotient of unit names) before pint sees the unit part, so no expression of
arbitrary shape (``2**2**2**99 m``) is ever evaluated.  The number is read by
the rule of every typed number (:func:`kinsens.core.numtext.exact_decimal`):
plain ASCII digits, its size judged from the text before its value is built.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction
from functools import lru_cache
from typing import Literal

import pint
import sympy

from kinsens.core.errors import ChainError
from kinsens.core.numtext import FLOAT_DIGITS, NumberError, exact_decimal

__all__ = [
    "registry",
    "parse_quantity",
    "parse_quantity_exact",
    "unit_factor",
    "parse_any_quantity",
    "Dimension",
    "format_quantity",
]

Dimension = Literal["length", "angle"]

# \d also matches look-alike digits (a full-width 12): captured here, refused by name in _decimal
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_UNIT_NAME = r"[A-Za-zµμΩ°][A-Za-z0-9_µμ]{0,30}"
_QUANTITY = re.compile(
    rf"\s*(?P<value>{_NUMBER})\s*(?P<unit>{_UNIT_NAME}(?:\s*[*/]\s*{_UNIT_NAME}){{0,3}})?\s*\Z"
)
MAX_LENGTH = 64


@lru_cache(maxsize=1)
def registry() -> pint.UnitRegistry:
    """The process-wide pint unit registry."""
    return pint.UnitRegistry()


@lru_cache(maxsize=1)
def _exact_registry() -> pint.UnitRegistry:
    """A pint registry computing in :class:`fractions.Fraction`: unit factors as exact decimals."""
    return pint.UnitRegistry(non_int_type=Fraction)


@lru_cache(maxsize=256)
def unit_factor(unit_text: str) -> tuple[sympy.Expr, str]:
    """The exact SI factor and dimension of a unit.

    Parameters
    ----------
    unit_text : str
        A pint unit expression such as ``"mm"``, ``"urad"``, ``"deg"``, ``"in"``.

    Returns
    -------
    factor : sympy.Expr
        Exact metres or radians per unit: a rational (``mm`` -> 1/1000,
        ``in`` -> 127/5000) or a rational multiple of pi (``deg`` -> pi/180).
    dimension : {"length", "angle", "other"}
        ``"other"`` for a unit that is neither exactly a length nor an angle.

    Raises
    ------
    ValueError
        For a unit pint does not know.
    """
    ureg = _exact_registry()
    try:
        unit = ureg.parse_units(unit_text)
    except Exception:  # pint raises assorted errors on odd unit text
        raise ValueError(f"unknown unit {unit_text!r}") from None
    # the unit must reduce to exactly metre or exactly radian: pint treats the
    # radian as dimensionless, so a dimensionality test alone would take
    # "3 m*rad" for a length
    _, root = ureg.get_root_units(unit)
    root_units = dict(root._units)
    one = ureg.Quantity(Fraction(1), unit)
    if root_units == {"meter": 1} and one.dimensionality == ureg.meter.dimensionality:
        factor = Fraction(one.to(ureg.meter).magnitude)
        return sympy.Rational(factor.numerator, factor.denominator), "length"
    if root_units == {"radian": 1} and one.dimensionless:
        factor = Fraction(one.to(ureg.radian).magnitude)
        # pint's pi is a 50-digit decimal: a factor that is a simple rational
        # multiple of it (deg, arcmin, arcsec, turn) is that multiple of pi exactly
        pi_decimal = Fraction(ureg.Quantity(Fraction(1), "pi").to("").magnitude)
        ratio = factor / pi_decimal
        if ratio.denominator <= 10**12:
            return sympy.Rational(ratio.numerator, ratio.denominator) * sympy.pi, "angle"
        return sympy.Rational(factor.numerator, factor.denominator), "angle"
    return sympy.Integer(1), "other"


def parse_quantity_exact(
    text: object,
    dimension: Dimension,
    *,
    file: str | None = None,
    where: str | None = None,
) -> sympy.Expr:
    """Read a quantity as an exact sympy value in SI (metres or radians).

    Like :func:`parse_quantity`, but the value is exact: the decimal as
    written times the exact unit factor (``"25 mm"`` -> 1/40,
    ``"10 urad"`` -> 1/100000, ``"30 deg"`` -> pi/6).
    """

    def fail(msg: str) -> ChainError:
        return ChainError(msg, file, where)

    if isinstance(text, (int, float)) and not isinstance(text, bool) and text == 0:
        return sympy.Integer(0)
    if not isinstance(text, str):
        raise fail(f'expected a quantity string like "3 um", got {type(text).__name__}')
    if len(text) > MAX_LENGTH:
        raise fail(f"quantity longer than {MAX_LENGTH} characters")
    match = _QUANTITY.match(text)
    if match is None:
        raise fail(f'not a quantity of the form "value unit": {text!r}')
    value = _decimal(match["value"], text, fail)
    exact_value = sympy.Rational(value.numerator, value.denominator)
    unit_text = match["unit"]
    if unit_text is None:
        if value == 0:
            return sympy.Integer(0)
        raise fail(f"quantity {text!r} has no unit (expected {'an angle' if dimension == 'angle' else 'a length'})")
    try:
        factor, kind = unit_factor(unit_text)
    except ValueError:
        raise fail(f"unknown unit {unit_text!r}") from None
    if kind != dimension:
        raise fail(f"{text!r} is not {'a length' if dimension == 'length' else 'an angle'}")
    si = exact_value * factor
    if not math.isfinite(float(si)):
        raise fail(f"value is not finite: {text!r}")
    if si != 0 and float(si) == 0:
        raise fail(f"value {text!r} too small (a float holds none so small: it would be read as 0)")
    return si


def _decimal(number: str, text: str, fail) -> Fraction:
    """The exact value of a quantity's number, by the rule of every typed number.

    Within a double's range (:data:`~kinsens.core.numtext.FLOAT_DIGITS`): the SI
    value becomes a float, so ``"1e-300 m"`` is a travel's end, ``"1e-400 mm"``
    (a float's 0) is refused.
    """
    try:
        return exact_decimal(number, digits=FLOAT_DIGITS)
    except NumberError as exc:
        if exc.kind == "large" and not math.isfinite(float(number)):
            raise fail(f"value is not finite: {text!r}") from None
        raise fail(str(exc)) from None


def parse_any_quantity(
    text: object,
    *,
    file: str | None = None,
    where: str | None = None,
) -> tuple[sympy.Expr, str]:
    """Read a length, an angle or a pure number, exactly (SI).

    Returns
    -------
    value : sympy.Expr
        Exact SI value (see :func:`parse_quantity_exact`).
    dimension : {"length", "angle", "number"}
        ``"number"`` for a bare number (a TOML number or a string without unit).
    """

    def fail(msg: str) -> ChainError:
        return ChainError(msg, file, where)

    if isinstance(text, bool):
        raise fail("expected a quantity or a number, got a boolean")
    if isinstance(text, (int, float)):
        if not math.isfinite(text):
            raise fail("value is not finite")
        value = Fraction(repr(text)) if isinstance(text, float) else Fraction(text)
        return sympy.Rational(value.numerator, value.denominator), "number"
    if not isinstance(text, str):
        raise fail(f'expected a quantity string like "3 mm", got {type(text).__name__}')
    if len(text) > MAX_LENGTH:
        raise fail(f"quantity longer than {MAX_LENGTH} characters")
    match = _QUANTITY.match(text)
    if match is None:
        raise fail(f'not a quantity of the form "value unit": {text!r}')
    if match["unit"] is None:
        value = _decimal(match["value"], text, fail)
        return sympy.Rational(value.numerator, value.denominator), "number"
    try:
        _, kind = unit_factor(match["unit"])
    except ValueError:
        raise fail(f"unknown unit {match['unit']!r}") from None
    if kind == "other":
        raise fail(f"{text!r} is neither a length nor an angle")
    return parse_quantity_exact(text, kind, file=file, where=where), kind  # type: ignore[arg-type]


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
        The value in metres (length) or radians (angle): the double nearest
        to the exact value of :func:`parse_quantity_exact`.

    Raises
    ------
    ChainError
        For text that is not ``"value unit"``, an unknown unit, a unit of the
        wrong dimension or a value that is not finite.
    """

    return float(parse_quantity_exact(text, dimension, file=file, where=where))


def format_quantity(value: float, dimension: Dimension) -> str:
    """Format an SI value as a quantity string that :func:`parse_quantity` reads back."""
    unit = "m" if dimension == "length" else "rad"
    return f"{value!r} {unit}"
