"""Symbolic forms of the worst-case engine's Gram entries: the canonical form modulo
sin^2 + cos^2 = 1 (against sympy's own reduction), the nested harmonic form (same value,
enclosures that contain every sample and are tighter), square roots kept out of sympy's
slow generic domain."""

from __future__ import annotations

import itertools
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


@pytest.mark.parametrize("builder,which", [(cs.ur5, "p"), (cs.panda, "r"), (cs.stanford, "p")])
def test_second_order_bound_holds_over_samples_and_tightens_small_boxes(builder, which):
    # every sign vector's second-order (interval Hessian) bound over a box is above F_s = |J_c (rho s)|^2
    # at points sampled in the box, F_s evaluated independently from the generated Jacobian kernel;
    # on small boxes it is tighter than the mean-value form it refines
    import dataclasses

    import kinsens
    from kinsens.analysis.worstcase.bounders import _GramBounder

    chain = builder()
    active = chain.resolve_active(None)
    rho_all = np.asarray(chain.rho(active), dtype=float)
    prep = G._prepare(chain, which, tuple(r > 0 for r in rho_all))
    assert prep.method == "gram" and prep.hess_program is not None
    rho = rho_all[list(prep.cols)]
    # (the polygon bound, which replaces it where formed, is left out: tests/test_polygon_bound.py)
    prep = dataclasses.replace(prep, polygon_form="", polygon_tensor=None, polygon_angles=())
    taylor = _GramBounder(prep, rho, [])
    plain = _GramBounder(dataclasses.replace(prep, hess_program=None, hess_pairs=()), rho, [])
    idx = list(prep.searched_idx)
    travel = np.array(chain.ranges)[idx]
    rng = np.random.default_rng(1)
    rows = slice(3, 6) if which == "r" else slice(0, 3)
    tighter = 0
    for width in (0.8, 0.1, 0.01):
        n = 60
        c = travel[:, 0] + rng.random((n, len(idx))) * (travel[:, 1] - travel[:, 0])
        lo, hi = c - width / 2, c + width / 2
        # one box per call: the bound is computed where F_s may exceed the box's own centre values
        ub = np.vstack([taylor.boxes(lo[b : b + 1], hi[b : b + 1], np.ones((1, taylor.ns), dtype=bool), -np.inf)[0]
                        for b in range(n)])
        ub1 = plain.boxes(lo, hi)[0]
        assert np.all(ub <= ub1 * (1 + 1e-12) + 1e-300)
        if width <= 0.1:
            tighter += int((ub.max(axis=1) < ub1.max(axis=1) * (1 - 1e-9)).sum())
        # the centre, random points and every corner (where a bound that drops a term fails first)
        corners = np.array(list(itertools.product((0.0, 1.0), repeat=len(idx))))
        for t in range(8 + len(corners)):
            u = (np.full((n, len(idx)), 0.5) if t == 0 else rng.random((n, len(idx))) if t < 8
                 else np.repeat(corners[t - 8][None, :], n, axis=0))
            Q = np.zeros((n, chain.n))
            Q[:, idx] = lo + u * (hi - lo)
            Jc = np.asarray(kinsens.jacobian(chain, Q))[:, rows, :][:, :, list(prep.cols)]  # (n, 3, m)
            F = (np.einsum("nim,sm->nsi", Jc, taylor.signs * rho) ** 2).sum(axis=2)  # (n, nS)
            assert np.all(F <= ub * (1 + 1e-9) + 1e-300), (width, float((F - ub).max()))
    # the second-order bound is active: the box's bound (its largest over the sign vectors) is tighter
    # on every small box
    assert tighter == 120


def test_polynomials_read_term_by_term_equal_the_expanded_ones():
    # _poly reads sums of monomials as they are and expands anything else: the same polynomial
    # and domain as sympy.Poly with its expansion, with and without surds taken as generators
    x, y, d = sympy.symbols("x y d")
    c, s = sympy.cos(x), sympy.sin(x)
    gens = (c, s, sympy.cos(y), sympy.sin(y), d)
    exprs = [
        3 * c**2 * d - sympy.Rational(7, 5) * s * sympy.cos(y) + 2,  # a sum of monomials
        (c + 2 * s) * (d - sympy.sin(y)) ** 2,  # products of sums: expanded
        sympy.sqrt(3) * c * s + sympy.sqrt(2) / 2 * d,  # surds
        (sympy.sqrt(3) * c + 1) * (s - sympy.sqrt(3) * d),  # surds in products
    ]
    for e in exprs:
        P, surds = G._poly(e, gens)
        assert P.as_expr().xreplace(surds).expand() == e.expand()
        if not surds:
            ref = sympy.Poly(e, *gens)
            assert P == ref and P.domain == ref.domain
        else:
            assert not P.domain.is_EX
