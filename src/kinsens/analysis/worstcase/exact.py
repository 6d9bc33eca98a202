"""Exact values for the symbolic steps: parsed numbers as rationals, and points inside travels.

A chain's parameters and constants enter the engine's symbolic steps as exact
rationals of their shortest decimals, so terms that cancel on paper cancel
exactly (a column on a rotation axis is recognised as zero), and a variable
the columns do not depend on is fixed at an exact value inside its travel.
"""

from __future__ import annotations

from typing import Any

import sympy

__all__ = ["exact_number", "fixed_value", "rationalized"]


def exact_number(value: Any) -> sympy.Rational:
    """An exact rational of a parsed number (a float, a Fraction, a sympy number): its shortest decimal."""
    if isinstance(value, sympy.Rational):
        return value
    if isinstance(value, sympy.Float):
        return sympy.Rational(str(value))
    return sympy.Rational(str(value))


def rationalized(e: sympy.Expr, subs: dict[sympy.Symbol, sympy.Expr]) -> sympy.Expr:
    """*e* with parameters replaced by exact values and every sympy Float by the rational of its decimal.

    Terms that cancel on paper then cancel exactly (``25 mm - 35 mm + 10 mm``
    is 0, not -1.7e-18), so a column on a rotation axis is recognised as zero.
    """
    e = e.xreplace(subs)
    floats = e.atoms(sympy.Float)
    if floats:
        e = e.xreplace({f: exact_number(f) for f in floats})
    return e


def fixed_value(lo: float, hi: float) -> sympy.Rational:
    """An exact value inside ``[lo, hi]`` (SI): 0 if in range, else the rational of the midpoint's decimal."""
    if lo <= 0.0 <= hi:
        return sympy.Integer(0)
    return exact_number(0.5 * (lo + hi))
