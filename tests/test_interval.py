"""Outward rounding of the interval arithmetic, against exact rational arithmetic.

Every enclosure must hold the exact real result: checked with
:class:`fractions.Fraction` on random doubles across the whole range
(subnormals, zeros, huge values, overflow to infinity), for the rounding
helpers and for ``+ - *`` of intervals, including the constant fast path.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from kinsens.core.interval import Interval, _down, _up

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
small = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=64)


def _exact(x: float) -> Fraction:
    return Fraction(x)


def _holds(lo: float, exact: Fraction, hi: float) -> bool:
    low_ok = lo == -math.inf or Fraction(lo) <= exact
    high_ok = hi == math.inf or exact <= Fraction(hi)
    return low_ok and high_ok


@settings(max_examples=400, deadline=None)
@given(a=finite, b=finite, op=st.sampled_from(["add", "sub", "mul"]))
def test_rounded_results_are_enclosed(a, b, op):
    with np.errstate(over="ignore", invalid="ignore"):
        r = {"add": np.add, "sub": np.subtract, "mul": np.multiply}[op](np.float64(a), np.float64(b))
    if math.isnan(r):
        return
    exact = {"add": _exact(a) + _exact(b), "sub": _exact(a) - _exact(b), "mul": _exact(a) * _exact(b)}[op]
    with np.errstate(over="ignore"):
        lo, hi = float(_down(np.array([r]))[0]), float(_up(np.array([r]))[0])
    assert _holds(lo, exact, hi), (a, b, op, r, lo, hi)
    # an overflow is finite really: its bound on the near side stays finite
    if r == math.inf:
        assert lo < math.inf
    if r == -math.inf:
        assert hi > -math.inf


def test_rounding_moves_every_value_outward():
    x = np.array([0.0, -0.0, 5e-324, -5e-324, 1e-310, 1.0, -1.0, 2.0, 1.5, 1e308, -1e308,
                  np.finfo(float).max, np.inf, -np.inf])
    with np.errstate(over="ignore"):
        d, u = _down(x), _up(x)
    finite_x = np.isfinite(x)
    assert np.all(d[finite_x] < x[finite_x]) and np.all(u[finite_x] > x[finite_x])
    assert d[-2] == np.finfo(float).max and u[-1] == -np.finfo(float).max
    assert d[-1] == -np.inf and u[-2] == np.inf


@settings(max_examples=300, deadline=None)
@given(a=small, w=st.floats(0, 1e3), c=small, v=st.floats(0, 1e3), t=st.floats(0, 1), s=st.floats(0, 1),
       constant=st.booleans())
def test_interval_products_and_sums_enclose_every_point(a, w, c, v, t, s, constant):
    x = Interval(np.array([a]), np.array([a + w]))
    if constant:  # a 0-d interval, as the programs' constants are (the fast path when non-negative)
        y = Interval(np.float64(abs(c)), np.float64(abs(c) + v))
        ylo, yhi = abs(c), abs(c) + v
    else:
        y = Interval(np.array([c]), np.array([c + v]))
        ylo, yhi = c, c + v
    px = Fraction(a) + (Fraction(a + w) - Fraction(a)) * Fraction(t)
    py = Fraction(ylo) + (Fraction(yhi) - Fraction(ylo)) * Fraction(s)
    for res, exact in ((x * y, px * py), (y * x, px * py), (x + y, px + py), (x - y, px - py)):
        lo, hi = float(np.ravel(res.lo)[0]), float(np.ravel(res.hi)[0])
        assert _holds(lo, exact, hi), (a, w, c, v, t, s, constant, lo, hi)


def test_program_float_values_follow_the_expressions_inside_their_enclosures():
    # every op the compiler emits: sums, products, negation, integer and half powers, 1/sqrt,
    # sin, cos, |.|, exp, log and a general power (exp of a product with log)
    import sympy

    from kinsens.core.interval import compile_intervals

    x, y = sympy.symbols("x y")
    exprs = [
        3 * x * y - sympy.Rational(7, 5) * y**3 + sympy.pi,
        -sympy.sin(2 * x + 1) * sympy.cos(y) + sympy.Abs(x - y),
        sympy.sqrt(x**2 + 1) + 1 / sympy.sqrt(y**2 + 2) + (x**2 + 3) ** sympy.Rational(3, 2),
        sympy.exp(x / 3) * sympy.log(y**2 + 1) + (y**2 + 1) ** sympy.Rational(1, 3),
        sympy.Integer(5),
    ]
    prog = compile_intervals(exprs, ("x", "y"))
    rng = np.random.default_rng(3)
    X, Y = rng.uniform(-3, 3, 200), rng.uniform(-3, 3, 200)
    vals = [np.broadcast_to(v, X.shape) for v in prog.values(X, Y)]
    boxes = prog(Interval.point(X), Interval.point(Y))
    fs = [sympy.lambdify((x, y), e, "numpy") for e in exprs]
    for v, b, f in zip(vals, boxes, fs):
        ref = np.broadcast_to(f(X, Y), X.shape)
        np.testing.assert_allclose(v, ref, rtol=1e-12, atol=1e-12)
        assert np.all(b.lo <= v) and np.all(v <= b.hi)
