"""Numeric checks of a chain: every entry finite and in range at the parameter values.

The grammar of :mod:`kinsens.model.expr` cannot catch ``1/l1`` with
``l1 = 0``, ``l1**(1/2)`` with ``l1 < 0`` or ``theta_t**16`` over a huge
travel; these checks do, for a chain being read
(:mod:`kinsens.model.chain.validate`) and for a chain given new parameter
values (:meth:`kinsens.model.chain.Chain.with_parameters`).  A joint's own
entry (its motion) is evaluated at the ends and the middle of the travel and
proven finite over it by an interval enclosure, and so is its derivative.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import sympy

from kinsens.model.expr import symbol

if TYPE_CHECKING:
    from kinsens.model.chain.form import Stage

__all__ = [
    "MAX_MAGNITUDE",
    "MAX_DERIVATIVE",
    "DH_ENTRIES",
    "stage_path",
    "key_values",
    "finite_real",
    "value_problem",
    "transform_problem",
    "numeric_problem",
    "dh_numeric_problem",
]

#: Largest magnitude (SI: metres, radians) of a parameter, a travel end, a
#: repeatability or a D-H entry evaluated over the travel: beyond it the
#: numerics (squares of Jacobian entries) overflow.
MAX_MAGNITUDE = 1e6
#: The entries of a D-H row, in the order of a row ``(joint, variable, a, alpha, d, theta)``'s last four.
DH_ENTRIES = ("a", "alpha", "d", "theta")


def stage_path(index: int, name: str) -> str:
    """Where a stage is in a chain file, for messages: ``"stages[3] (tilt)"`` (indices count from 0)."""
    return f"stages[{index}] ({name})"



def value_problem(expr: sympy.Expr, exact: Mapping[str, sympy.Expr]) -> str | None:
    """What is wrong with a placement entry at the exact parameter values *exact* (None if fine)."""
    value = finite_real(expr.xreplace({symbol(k): v for k, v in exact.items()}))
    if value is None:
        return "not a finite real number with the parameter values"
    if abs(value) > MAX_MAGNITUDE:
        return f"magnitude larger than {MAX_MAGNITUDE:g} (SI)"
    return None


def transform_problem(matrix: sympy.Matrix, exact: Mapping[str, sympy.Expr]) -> str | None:
    """What is wrong with the first bad entry of a 4 x 4 transform at the parameter values (None if fine)."""
    for e in matrix:
        problem = value_problem(e, exact)
        if problem:
            return problem
    return None


def key_values(values: Mapping[str, float]) -> str:
    """``"l1 = 0.45, l2 = 0.06"`` for messages."""
    return ", ".join(f"{k} = {v!r}" for k, v in values.items())


def numeric_problem(stages: Sequence[Stage], parameters: Mapping[str, float]) -> tuple[str, str] | None:
    """``(where, what)`` if a stage's placement, axis, pivot or motion is not a finite real number at the parameter values.

    The motion is evaluated at the low end, the middle and the high end of the
    travel, proven finite over it by an interval enclosure, and so is its
    derivative (the joint's rate).  Catches what the grammar cannot: ``1/l1``
    with ``l1 = 0``, ``l1**(1/2)`` with ``l1 < 0``, ``theta_t**16`` over a huge travel.
    """
    env = {symbol(k): sympy.Rational(repr(float(v))) for k, v in parameters.items()}  # exact decimals
    for i, stage in enumerate(stages):
        at = stage_path(i, stage.name)
        for key, entries in (("placement", tuple(stage.placement)), ("axis", stage.axis), ("error_pivot", stage.error_pivot)):
            for e in entries:
                number = finite_real(sympy.sympify(e).xreplace(env))
                if number is None:
                    return f"{at}.{key}", "not a finite real number with the parameter values"
                if abs(number) > MAX_MAGNITUDE:
                    return f"{at}.{key}", f"magnitude larger than {MAX_MAGNITUDE:g}"
        problem = _own_entry_problem(stage, stage.motion, env)
        if problem:
            return f"{at}.motion", problem
    return None


def dh_numeric_problem(
    stages: Sequence[Stage], rows: Sequence[tuple[Any, ...]], parameters: Mapping[str, float]
) -> tuple[str, str] | None:
    """``(where, what)`` if a D-H entry is not a finite real number at the parameter values (see :func:`numeric_problem`)."""
    env = {symbol(k): sympy.Rational(repr(float(v))) for k, v in parameters.items()}
    for i, (stage, row) in enumerate(zip(stages, rows)):
        for key, entry in zip(DH_ENTRIES, row[2:]):
            where = f"{stage_path(i, stage.name)}.{key}"
            if stage.symbol in entry.free_symbols:
                problem = _own_entry_problem(stage, entry, env)
            else:
                number = finite_real(entry.xreplace(env))
                problem = None
                if number is None:
                    problem = "not a finite real number with the parameter values"
                elif abs(number) > MAX_MAGNITUDE:
                    problem = f"magnitude larger than {MAX_MAGNITUDE:g}"
            if problem:
                return where, problem
    return None


def _own_entry_problem(stage: Stage, entry: sympy.Expr, env: Mapping[sympy.Symbol, sympy.Expr]) -> str | None:
    """What is wrong with a joint's own entry (its motion) over the travel, or None."""
    lo, hi = stage.range
    points = (lo, 0.5 * (lo + hi), hi)
    expr = sympy.sympify(entry).xreplace(env)
    for q in points:
        number = finite_real(expr.xreplace({stage.symbol: sympy.Float(q)}))
        if number is None:
            return f"not a finite real number with the parameter values at {stage.variable} = {q!r}"
        if abs(number) > MAX_MAGNITUDE:
            return f"magnitude larger than {MAX_MAGNITUDE:g} at {stage.variable} = {q!r}"
    if not _finite_over(expr, stage.variable, lo, hi):
        return f"not provably finite over the travel {stage.variable} in [{lo!r}, {hi!r}] (a pole inside it?)"
    # the Jacobian column of the stage is this derivative times bounded
    # geometry: prove it finite (and not huge) over the travel as well
    slope = _slope(sympy.sympify(entry), stage.symbol).xreplace(env)
    for q in points:
        number = finite_real(slope.xreplace({stage.symbol: sympy.Float(q)}))
        if number is None or abs(number) > MAX_DERIVATIVE:
            return (
                f"its derivative in {stage.variable} is not finite (or larger than {MAX_DERIVATIVE:g})"
                f" at {stage.variable} = {q!r}: the Jacobian would not be"
            )
    bound = _enclosure_magnitude(slope, stage.variable, lo, hi)
    if bound is not None and not bound <= MAX_DERIVATIVE:
        return (
            f"its derivative in {stage.variable} is not provably finite (at most {MAX_DERIVATIVE:g}) over the travel"
            f" {stage.variable} in [{lo!r}, {hi!r}]: the Jacobian would not be"
        )
    return None


@lru_cache(maxsize=1024)
def _slope(expr: sympy.Expr, variable: sympy.Symbol) -> sympy.Expr:
    """``d expr / d variable`` (cached: a sweep over parameter values differentiates once)."""
    return sympy.diff(expr, variable)


#: Largest magnitude of the derivative of a joint's own D-H entry in its
#: variable (an enclosure over the travel): a gear ratio of 1e6 passes, the
#: slope of ``d_x**(1/2)`` near 0 does not.
MAX_DERIVATIVE = 1e9


def _enclosure_magnitude(expr: sympy.Expr, variable: str, lo: float, hi: float) -> float | None:
    """Largest magnitude of an interval enclosure of *expr* over ``variable in [lo, hi]``.

    ``inf`` when the enclosure is not finite; None when the interval compiler
    does not know a construct of *expr* (the point checks stand alone then).
    """
    import numpy as np

    from kinsens.core.interval import Interval, compile_intervals

    if not expr.free_symbols:
        number = finite_real(expr)
        return math.inf if number is None else abs(number)
    try:
        program = compile_intervals([expr], [variable])
    except ValueError:
        return None
    # the whole travel first; when that enclosure is too wide (the dependency problem
    # of interval arithmetic), pieces of it: 8, 64, then 512 (bounded work)
    top = math.inf
    for pieces in (1, 8, 64, 512):
        cuts = np.linspace(lo, hi, pieces + 1)
        cuts[0], cuts[-1] = lo, hi
        (enclosure,) = program(Interval(cuts[:-1].astype(np.float64), cuts[1:].astype(np.float64)))
        with np.errstate(all="ignore"):
            top = float(np.max(np.maximum(np.abs(enclosure.lo), np.abs(enclosure.hi))))
        if math.isfinite(top) and top <= MAX_DERIVATIVE:
            return top
    return top if math.isfinite(top) else math.inf


def _finite_over(expr: sympy.Expr, variable: str, lo: float, hi: float) -> bool:
    """Whether an interval enclosure of *expr* over ``variable in [lo, hi]`` is finite.

    Sampling three points misses a pole between them (``1/(d - 0.03)`` over
    0-0.1 m); the outward-rounded enclosure of :mod:`kinsens.core.interval` does not.
    An enclosure can only be wider than the true range, so a finite one proves
    the entry finite over the whole travel.
    """
    import numpy as np

    from kinsens.core.interval import Interval, compile_intervals

    try:
        program = compile_intervals([expr], [variable])
    except ValueError:  # a construct the interval compiler does not know: keep the point checks
        return True
    (enclosure,) = program(Interval(np.float64(lo), np.float64(hi)))
    return bool(np.all(np.isfinite(enclosure.lo)) and np.all(np.isfinite(enclosure.hi)))


def finite_real(value: sympy.Expr) -> float | None:
    """*value* as a float if it is a finite real number, else None."""
    if isinstance(value, sympy.Rational):  # exact: finite and real (most entries; no evalf needed)
        number = float(value)
        return number if math.isfinite(number) else None
    try:
        z = complex(value.evalf(20))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return None
    if not (math.isfinite(z.real) and math.isfinite(z.imag)) or abs(z.imag) > 1e-12 * max(1.0, abs(z.real)):
        return None
    return z.real
