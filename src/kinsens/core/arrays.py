"""Checking numbers and arrays given to the Python API: real, finite floats only.

One rule for every numeric entry point (:func:`kinsens.sigma`,
:func:`kinsens.jacobian`, :func:`kinsens.analysis.sensitivity.sigma_from_jacobian`,
parameter values, budgets): integers and floats are accepted and converted to
float64; booleans, complex numbers, dates and times, strings, objects and any
NaN or infinity are refused with a :class:`~kinsens.core.errors.UsageError`
(a ``ValueError``) that says what was wrong, instead of a silent wrong answer.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from kinsens.core.errors import UsageError

__all__ = ["real_array", "real_number"]

_KINDS = {
    "b": "booleans",
    "c": "complex numbers",
    "M": "dates (datetime64)",
    "m": "time spans (timedelta64)",
    "U": "strings",
    "S": "bytes",
    "O": "Python objects",
    "V": "records",
}


def real_array(value: Any, what: str, *, finite: bool = True) -> np.ndarray:
    """*value* as a float64 array, refusing anything that is not real finite numbers.

    Parameters
    ----------
    value : array_like
        Numbers (int or float dtype).
    what : str
        How the argument is named in the message (``"Q"``, ``"rho"``).
    finite : bool, default True
        Check that every entry is finite; False leaves that to a later
        ``real_array`` of the same values (a kernel's, chunk by chunk).

    Returns
    -------
    ndarray of float64
        Same shape.

    Raises
    ------
    UsageError
        For booleans, complex numbers, datetime64/timedelta64, strings,
        objects, or any NaN or infinity.
    """
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise UsageError(f"{what} must be an array of real numbers ({' '.join(str(exc).split())[:100]})") from None
    kind = arr.dtype.kind
    if kind not in "iuf":
        raise UsageError(f"{what} must hold real numbers (int or float), got {_KINDS.get(kind, arr.dtype.name)} (dtype {arr.dtype})")
    out = arr.astype(np.float64, copy=False)
    if finite and not _all_finite(out):
        bad = "NaN" if np.isnan(out).any() else "an infinity"
        raise UsageError(f"{what} must hold finite numbers, got {bad}")
    return out


#: Arrays of at most this many entries are checked entry by entry in Python: for one
#: configuration that takes a tenth of the time of numpy's ``isfinite`` and ``all`` calls.
_SMALL = 64


def _all_finite(arr: np.ndarray) -> bool:
    """Whether every entry of the float64 array *arr* is finite.

    A large array is summed first: the sum is finite only when every entry is
    (a NaN or an infinity makes it NaN or infinite), and it reads the array once
    without a temporary of its size.  A sum that is not finite (an entry that is
    not, or finite entries whose sum overflows) falls back to the entrywise test.
    """
    if arr.size <= _SMALL:
        return all(map(math.isfinite, arr.ravel().tolist()))
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(np.add.reduce(arr, axis=None))
    return math.isfinite(total) or bool(np.isfinite(arr).all())


def real_number(value: Any, what: str, *, positive: bool = False) -> float:
    """*value* as a finite float (a real ``int`` or ``float``; not a bool, string or complex).

    Raises
    ------
    UsageError
        For anything else, NaN, an infinity, or (with *positive*) a value <= 0.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise UsageError(f"{what} must be a real number, got {type(value).__name__} {_short(value)}")
    try:
        number = float(value)
    except (OverflowError, ValueError, TypeError):
        raise UsageError(f"{what} must be a finite real number, got {_short(value)}") from None
    if not math.isfinite(number):
        raise UsageError(f"{what} must be a finite number, got {number!r}")
    if positive and not number > 0:
        raise UsageError(f"{what} must be positive, got {number!r}")
    return number


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
