"""Numbers as typed: the one rule for every decimal number a user writes.

Chain files (expressions and quantities), URDF attributes and command-line
values all read their numbers here.  A number is plain ASCII (a full-width
``１２`` or an Arabic-Indic digit is refused, as look-alike names are), and
its exact value needs at most :data:`MAX_DIGITS` digits in numerator and
denominator.  The size is judged from the text first, its exponent read
before any exact value is built: ``1e-999999999`` is refused at once instead
of building a power of ten with a billion digits.
"""

from __future__ import annotations

import re
from fractions import Fraction

__all__ = ["MAX_DIGITS", "FLOAT_DIGITS", "NumberError", "ascii_problem", "size_problem", "exact_decimal"]

#: Most digits the exact value of a number may need (numerator and denominator).
MAX_DIGITS = 40
#: The same bound for a number that becomes a float (a travel, a repeatability): a double's
#: decimal range, 5e-324 .. 1.8e308.
FLOAT_DIGITS = 324
_DECIMAL = re.compile(r"(?P<sign>[+-]?)(?P<int>[0-9]*)(?:\.(?P<frac>[0-9]*))?(?:[eE](?P<exp>[+-]?[0-9]+))?\Z")


class NumberError(ValueError):
    """A number's text breaks the rule.

    Attributes
    ----------
    kind : {"ascii", "syntax", "large", "small", "digits"}
        What is wrong; the message says it in words.
    """

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def ascii_problem(text: str, what: str) -> str | None:
    """Why *text* is not plain ASCII (its first other character named), or None.

    ``ascii_problem("１２", "number")`` is ``"number '１２' is not plain ASCII
    (character '１', U+FF11)"``.
    """
    odd = next((c for c in text if not c.isascii()), None)
    if odd is None:
        return None
    return f"{what} {text!r} is not plain ASCII (character {odd!r}, U+{ord(odd):04X})"


def size_problem(value: Fraction, digits: int = MAX_DIGITS) -> str | None:
    """Why an exact number needs more than *digits* digits, or None when it fits.

    The words complete a subject: ``"number in expression " + size_problem(x)``.
    """
    limit = 10**digits
    if max(abs(value.numerator), value.denominator) <= limit:
        return None
    return _size_words(abs(value) > limit, abs(value) < Fraction(1, 10**12), digits)


def _size_words(large: bool, small: bool, digits: int) -> str:
    if large:
        return "too large"
    if small:
        return f"too small (its exact value needs more than {digits} digits)"
    return f"has too many digits (more than {digits})"


def exact_decimal(text: str, largest: float | None = None, *, digits: int = MAX_DIGITS) -> Fraction:
    """The exact value of a decimal number as written (``"2.5e-3"`` -> 1/400).

    Parameters
    ----------
    text : str
        ``[+-]digits[.digits][e[+-]digits]`` in ASCII digits, nothing around it.
    largest : float, optional
        Largest magnitude accepted.
    digits : int, default MAX_DIGITS
        Most digits the exact value may need.  An expression passes more for
        its literals (cheap to build), then checks its value as a whole with
        :func:`size_problem`: ``1/1e-400`` is too large, not too small.  A
        quantity that becomes a float passes :data:`FLOAT_DIGITS`.

    Raises
    ------
    NumberError
        For text that is not ASCII or not a decimal number, a magnitude above
        *largest*, or an exact value needing more than *digits* digits;
        judged from the text before the value is built, so the time taken
        never grows with the exponent.
    """
    problem = ascii_problem(text, "number")
    if problem:
        raise NumberError("ascii", f"{problem}: write numbers in ASCII digits")
    match = _DECIMAL.match(text)
    if match is None or not (match["int"] or match["frac"]):
        raise NumberError("syntax", f"not a number: {text!r}")
    frac = match["frac"] or ""
    mantissa = (match["int"] + frac).lstrip("0")
    if not mantissa:
        return Fraction(0)
    stripped = mantissa.rstrip("0")
    # value = int(stripped) * 10**shift; the exponent's text is read without building it
    exp_text = (match["exp"] or "0").lstrip("+")
    negative_exp = exp_text.startswith("-")
    exp_digits = exp_text.lstrip("-").lstrip("0") or "0"
    if len(exp_digits) > 9:
        order = -(10**9) if negative_exp else 10**9
        shift = order
    else:
        exponent = -int(exp_digits) if negative_exp else int(exp_digits)
        shift = exponent - len(frac) + (len(mantissa) - len(stripped))
        order = shift + len(stripped) - 1  # 10**order <= |value| < 10**(order + 1)
    too_large = order > digits or (largest is not None and order > _order_of(largest))
    if too_large:
        raise _large(text, largest, digits)
    if order + 1 <= -digits:  # |value| < 10**-digits: its denominator has more digits
        raise NumberError("small", f"number {text!r} {_size_words(False, True, digits)}")
    if len(stripped) > 3 * digits + 20:  # never fits: 1/2**132, the most digits of a 40-digit fraction, has 132
        raise NumberError("digits", f"number {text!r} {_size_words(False, order < -12, digits)}")
    value = Fraction(int(stripped)) * Fraction(10) ** shift
    if match["sign"] == "-":
        value = -value
    if largest is not None and abs(value) > Fraction(largest):
        raise _large(text, largest, digits)
    problem = size_problem(value, digits)
    if problem:
        raise NumberError("large" if problem == "too large" else "small" if problem.startswith("too small") else "digits",
                          f"number {text!r} {problem}")
    return value


def _order_of(largest: float) -> int:
    """The decimal order of *largest* (1e6 -> 6): a value of higher order is larger."""
    return len(str(int(largest))) - 1 if largest >= 1 else 0


def _large(text: str, largest: float | None, digits: int) -> NumberError:
    if largest is None:
        return NumberError("large", f"number {text!r} too large (a magnitude larger than 1e{digits})")
    return NumberError("large", f"number {text!r} is larger than {largest:g} in magnitude")
