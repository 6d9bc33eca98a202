"""Symbolic forms of the worst-case engine's Gram entries: the canonical form modulo
sin^2 + cos^2 = 1 (against sympy's own reduction), the nested harmonic form (same value,
enclosures that contain every sample and are tighter), square roots kept out of sympy's
slow generic domain."""

from __future__ import annotations

import random
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy

sys.path.insert(0, str(Path(__file__).resolve().parent))

import chains_suite as cs

from kinsens.analysis.worstcase import gram as G
from kinsens.analysis.worstcase.search import maximize_index
from kinsens.core.interval import Interval, compile_intervals

x, y, z, L = sympy.symbols("x y z L")
ATOMS = [sympy.sin(x), sympy.cos(x), sympy.sin(y), sympy.cos(y), sympy.cos(z), sympy.sin(z), L,
         sympy.sqrt(3), sympy.sqrt(2), sympy.Rational(1, 3)]


def random_poly(rng: random.Random) -> sympy.Expr:
    e = sum(sympy.Mul(*rng.choices(ATOMS, k=rng.randint(1, 5))) * rng.randint(-3, 3) for _ in range(6))
    return e * (sympy.cos(x) + rng.choice([L, sympy.sqrt(3), 1]) * sympy.sin(y))


def reduced_reference(e: sympy.Expr) -> sympy.Expr:
    e = sympy.expand(e)
    angles = sorted({a.args[0] for a in e.atoms(sympy.sin, sympy.cos)}, key=sympy.default_sort_key)
    S = [sympy.sin(a) for a in angles]
    C = [sympy.cos(a) for a in angles]
    _, r = sympy.reduced(e, [c**2 + s**2 - 1 for c, s in zip(C, S)], *C, *S, order="lex")
    return sympy.expand(r)


@pytest.mark.parametrize("seed", range(25))
def test_canonical_form_equals_sympys_reduction(seed):
    e = random_poly(random.Random(seed))
    got = G._canonical(e)
    assert sympy.expand(got - reduced_reference(e)) == 0
    assert not got.atoms(sympy.Dummy)
    # identities cancel: the form of sin^2 + cos^2 (times anything) is that thing
    assert G._canonical(sympy.expand(e * (sympy.sin(z) ** 2 + sympy.cos(z) ** 2))) == G._canonical(e)


@pytest.mark.parametrize("seed", range(25))
def test_nested_form_has_the_same_value_and_encloses_samples(seed):
    rng = random.Random(seed)
    e = G._canonical(random_poly(rng))
    n = G._nested(e, [x, y, z], [L])
    assert not n.atoms(sympy.Dummy)
    f0 = sympy.lambdify((x, y, z, L), e, "numpy")
    f1 = sympy.lambdify((x, y, z, L), n, "numpy")
    pts = np.random.default_rng(seed).uniform(-3, 3, (200, 4))
    assert np.allclose(f0(*pts.T), f1(*pts.T), rtol=1e-12, atol=1e-12)
    prog = compile_intervals([n], ("x", "y", "z", "L"))
    lo, hi = pts[:50] - 0.3, pts[:50] + 0.3
    (box,) = prog(*[Interval(lo[:, j], hi[:, j]) for j in range(4)], shape=(50,))
    for t in np.linspace(0, 1, 7):
        q = lo + t * (hi - lo) * np.random.default_rng(int(t * 100)).random(lo.shape)
        v = f0(*q.T)
        assert np.all(box.lo <= v + 1e-12) and np.all(v <= box.hi + 1e-12)


def test_nested_form_tightens_an_arms_position_gram():
    # the position Gram entries of UR5: the nested harmonic form's enclosures are at least 1.5x tighter
    captured = []
    real = G.compile_intervals

    def spy(exprs, variables, *a, **k):
        exprs = list(exprs)
        captured.append((exprs, tuple(variables)))
        return real(exprs, variables, *a, **k)

    chain = cs.ur5()
    moving = tuple(r > 0 for r in chain.rho(chain.resolve_active(None)))
    try:
        G.compile_intervals = spy
        prep = G._prepare_uncached(chain, "p", moving, deadline=float("inf"))[0]
    finally:
        G.compile_intervals = real
    P = len(prep.pairs)
    plain, variables = next(c for c in captured if len(c[0]) == P)
    syms = {s.variable: s.symbol for s in chain.stages}
    nested = compile_intervals([G._nested(e, [syms[v] for v in variables], []) for e in plain], variables)
    flat = compile_intervals(plain, variables)
    rng = np.random.default_rng(0)
    c = rng.uniform(-3, 3, (500, len(variables)))
    X = [Interval(c[:, j] - 0.2, c[:, j] + 0.2) for j in range(len(variables))]
    wn = sum(float(np.mean(r.hi - r.lo)) for r in nested(*X, shape=(500,)))
    wf = sum(float(np.mean(r.hi - r.lo)) for r in flat(*X, shape=(500,)))
    assert wf >= 1.5 * wn


def test_square_roots_become_generators_of_a_rational_ring():
    e = sympy.expand((sympy.sqrt(3) * sympy.cos(x) + sympy.sin(x) / 2) ** 3)
    poly, surds = G._poly(e, [sympy.cos(x), sympy.sin(x)])
    assert not poly.domain.is_EX and list(surds.values()) == [sympy.sqrt(3)]
    assert sympy.expand(poly.as_expr().xreplace(surds) - e) == 0


def test_ur5_position_index_certifies_in_half_the_default_budget():
    r = maximize_index(cs.ur5(), "p", None, budget=8_000_000)
    assert r.certified and r.gap <= 1e-6


def test_the_symbolic_gram_cap_follows_the_constants_domain():
    # rationals and square roots of integers keep the polynomial ring rational: the larger cap
    assert G._gram_cap([sympy.sqrt(3) * sympy.cos(x) + sympy.sin(sympy.Rational(7, 10)) * L]) == G._SYMBOLIC_GRAM_MAX_OPS
    # sin(pi/5) is a nested radical: sympy's generic domain, the smaller cap
    assert G._gram_cap([sympy.sin(sympy.pi / 5) * sympy.cos(x)]) == G._SYMBOLIC_GRAM_MAX_OPS_GENERIC
    # the 7-stage chain (decimal twists) and Jaco (sqrt(3)) form their position Gram matrices symbolically
    for chain in (cs.seven_stage(), cs.jaco()):
        moving = tuple(r > 0 for r in chain.rho(chain.resolve_active(None)))
        assert G._prepare(chain, "p", moving).method == "gram"


def test_surely_nonzero_rejects_non_identities_and_never_an_identity():
    assert G._surely_nonzero(sympy.sin(x) * sympy.cos(y) - sympy.cos(x) * L)
    assert G._surely_nonzero(sympy.Integer(3))
    # identities (zero for every value) are never called non-zero, however they are written
    for e in (sympy.sin(x) ** 2 + sympy.cos(x) ** 2 - 1, sympy.sin(2 * x) - 2 * sympy.sin(x) * sympy.cos(x),
              L * (sympy.cos(x + y) - sympy.cos(x) * sympy.cos(y) + sympy.sin(x) * sympy.sin(y))):
        assert not G._surely_nonzero(e)
