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
from kinsens.analysis.worstcase import structure
from kinsens.analysis.worstcase import trig as T
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG, SearchConfig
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
    got = T.canonical(e, DEFAULT_CONFIG)
    assert sympy.expand(got - reduced_reference(e)) == 0
    assert not got.atoms(sympy.Dummy)
    # identities cancel: the form of sin^2 + cos^2 (times anything) is that thing
    assert T.canonical(sympy.expand(e * (sympy.sin(z) ** 2 + sympy.cos(z) ** 2)), DEFAULT_CONFIG) == T.canonical(e, DEFAULT_CONFIG)


@pytest.mark.parametrize("seed", range(25))
def test_nested_form_has_the_same_value_and_encloses_samples(seed):
    rng = random.Random(seed)
    e = T.canonical(random_poly(rng), DEFAULT_CONFIG)
    n = T.nested(e, [x, y, z], [L])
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
    real = T.compile_intervals

    def spy(exprs, variables, *a, **k):
        exprs = list(exprs)
        captured.append((exprs, tuple(variables)))
        return real(exprs, variables, *a, **k)

    chain = cs.ur5()
    moving = tuple(r > 0 for r in chain.rho(chain.resolve_active(None)))
    G.clear_caches()  # (a cold preparation: every program is compiled)
    try:
        T.compile_intervals = spy
        prep = G.prepare_index(chain, "p", moving)
    finally:
        T.compile_intervals = real
    P = len(prep.pairs)
    plain, variables = next(c for c in captured if len(c[0]) == P)
    syms = {s.variable: s.symbol for s in chain.stages}
    nested = compile_intervals([T.nested(e, [syms[v] for v in variables], []) for e in plain], variables)
    flat = compile_intervals(plain, variables)
    rng = np.random.default_rng(0)
    c = rng.uniform(-3, 3, (500, len(variables)))
    X = [Interval(c[:, j] - 0.2, c[:, j] + 0.2) for j in range(len(variables))]
    wn = sum(float(np.mean(r.hi - r.lo)) for r in nested(*X, shape=(500,)))
    wf = sum(float(np.mean(r.hi - r.lo)) for r in flat(*X, shape=(500,)))
    assert wf >= 1.5 * wn


def test_square_roots_become_generators_of_a_rational_ring():
    e = sympy.expand((sympy.sqrt(3) * sympy.cos(x) + sympy.sin(x) / 2) ** 3)
    poly, surds = T.poly(e, [sympy.cos(x), sympy.sin(x)])
    assert not poly.domain.is_EX and list(surds.values()) == [sympy.sqrt(3)]
    assert sympy.expand(poly.as_expr().xreplace(surds) - e) == 0


def test_ur5_position_index_certifies_in_half_the_default_budget():
    r = maximize_index(cs.ur5(), "p", None, budget=8_000_000)
    assert r.certified and r.gap <= 1e-6


def test_the_symbolic_gram_cap_follows_the_constants_domain():
    # rationals and square roots of integers keep the polynomial ring rational: the larger cap
    cap = structure.gram_cap([sympy.sqrt(3) * sympy.cos(x) + sympy.sin(sympy.Rational(7, 10)) * L], DEFAULT_CONFIG)
    assert cap == DEFAULT_CONFIG.symbolic_gram_max_ops
    # sin(pi/5) is a nested radical: sympy's generic domain, the smaller cap
    cap = structure.gram_cap([sympy.sin(sympy.pi / 5) * sympy.cos(x)], DEFAULT_CONFIG)
    assert cap == DEFAULT_CONFIG.symbolic_gram_max_ops_generic
    # the 7-stage chain (decimal twists) and Jaco (sqrt(3)) form their position Gram matrices symbolically
    for chain in (cs.seven_stage(), cs.jaco()):
        moving = tuple(r > 0 for r in chain.rho(chain.resolve_active(None)))
        assert G.prepare_index(chain, "p", moving).method == "gram"


def test_surely_nonzero_rejects_non_identities_and_never_an_identity():
    assert T.surely_nonzero(sympy.sin(x) * sympy.cos(y) - sympy.cos(x) * L)
    assert T.surely_nonzero(sympy.Integer(3))
    # identities (zero for every value) are never called non-zero, however they are written
    for e in (sympy.sin(x) ** 2 + sympy.cos(x) ** 2 - 1, sympy.sin(2 * x) - 2 * sympy.sin(x) * sympy.cos(x),
              L * (sympy.cos(x + y) - sympy.cos(x) * sympy.cos(y) + sympy.sin(x) * sympy.sin(y))):
        assert not T.surely_nonzero(e)


@pytest.mark.parametrize("builder,which", [(cs.ur5, "p"), (cs.panda, "r"), (cs.stanford, "p")])
def test_second_order_bound_holds_over_samples_and_tightens_small_boxes(builder, which):
    # every sign vector's second-order (interval Hessian) bound over a box is above F_s = |J_c (rho s)|^2
    # at points sampled in the box, F_s evaluated independently from the generated Jacobian kernel;
    # on small boxes it is tighter than the mean-value form it refines
    import dataclasses

    import kinsens
    from kinsens.analysis.worstcase.bounders import GramBounder

    chain = builder()
    active = chain.resolve_active(None)
    rho_all = np.asarray(chain.rho(active), dtype=float)
    prep = G.prepare_index(chain, which, tuple(r > 0 for r in rho_all))
    assert prep.method == "gram" and prep.hessian is not None
    rho = rho_all[list(prep.cols)]
    # (the polygon bound, which replaces it where formed, is left out: tests/test_polygon_bound.py)
    prep = dataclasses.replace(prep, polygon=None)
    taylor = GramBounder(prep, rho)
    plain = GramBounder(dataclasses.replace(prep, hessian=None), rho)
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
        P, surds = T.poly(e, gens)
        assert P.as_expr().xreplace(surds).expand() == e.expand()
        if not surds:
            ref = sympy.Poly(e, *gens)
            assert P == ref and P.domain == ref.domain
        else:
            assert not P.domain.is_EX


# ---------------------------------------------------------------------------
# near identities (kinsens.analysis.worstcase.near): what is split off is bounded


@pytest.mark.parametrize("seed", range(12))
def test_the_ring_path_reduces_to_the_canonical_form(seed):
    # read node by node into the ring and reduced there: the canonical form of _canonical, exactly
    from kinsens.analysis.worstcase import near

    e = random_poly(random.Random(seed))
    rg = near.make_ring([e], DEFAULT_CONFIG)
    (p,) = near.to_ring(rg, [e])
    assert sympy.expand(near.to_expr(rg, near.reduce(rg, p)) - T.canonical(e, DEFAULT_CONFIG)) == 0


def test_split_off_monomials_are_bounded_by_their_sum():
    from fractions import Fraction

    from kinsens.analysis.worstcase import near

    rng = random.Random(5)
    e = sum(sympy.Rational(rng.randint(-9, 9), 10 ** rng.randint(0, 14)) * sympy.Mul(*rng.choices(ATOMS[:6], k=3))
            for _ in range(40)) + L * sympy.Rational(1, 10**15) * sympy.cos(x)
    rg = near.make_ring([e], DEFAULT_CONFIG)
    (p,) = near.to_ring(rg, [e])
    kept, total = near.split_small(rg, p, Fraction(1, 10**9))
    gone = near.to_expr(rg, p - kept)
    assert 0 < total <= Fraction(1, 10**9) and len(kept) < len(p)
    # the monomial holding the parameter L is never split off, however small
    assert L in near.to_expr(rg, kept).free_symbols and L not in gone.free_symbols
    f = sympy.lambdify((x, y, z), gone, "numpy")
    pts = np.random.default_rng(0).uniform(-4, 4, (200, 3))
    assert np.all(np.abs(f(*pts.T)) <= float(total))
    # long rationals rounded to 64 bits: the error is what the bound adds
    c = sympy.Rational(10**45 + 7, 3 * 10**44)
    r, err = near.round_long(rg, near.to_ring(rg, [c * sympy.cos(x)])[0], DEFAULT_CONFIG)
    assert 0 < err <= abs(Fraction(int(c.p), int(c.q))) * Fraction(1, 2**63)
    assert max(int(a) for a in (abs(list(r.values())[0].numerator), list(r.values())[0].denominator)) < 2**70


def _near_violations(chain, which, rng, slack=True, widths=(1e-9, 1e-3, 0.3), nbox=6, samples=5, config=None):
    """Bounds of the near identities' path against F_s of the exact model: over boxes of the searched
    variables, sampled configurations in the travels (a merged sum split at random among its
    variables, the other variables anywhere) never exceed the box's bound, and the lower bound at a
    centre never exceeds F_s at such configurations (the preparation under *config*).  Returns
    (violations, the preparation)."""
    import kinsens
    from kinsens.analysis.worstcase.bounders import GramBounder

    config = DEFAULT_CONFIG if config is None else config
    rho_all = np.asarray(chain.rho(None), dtype=float)
    prep = G.prepare_index(chain, which, tuple(r > 0 for r in rho_all), config=config)
    assert prep.method == "gram" and prep.near is not None
    rho = rho_all[list(prep.cols)]
    B = GramBounder(prep, rho, config)
    box = np.asarray(chain.ranges, dtype=float)
    if slack:
        B.set_slack(prep.near_slack(chain, box))
    idx = list(prep.searched_idx)
    merged = dict(prep.merged)
    lo0, hi0 = box[idx, 0].copy(), box[idx, 1].copy()
    for k, i in enumerate(idx):
        for w, sg in merged.get(i, ()):
            lo0[k] += min(sg * box[w, 0], sg * box[w, 1])
            hi0[k] += max(sg * box[w, 0], sg * box[w, 1])

    def configurations(X):
        Q = box[:, 0] + rng.random((X.shape[0], chain.n)) * (box[:, 1] - box[:, 0])
        for n, xv in enumerate(X):
            for k, i in enumerate(idx):
                terms = [(i, 1), *merged.get(i, ())]
                spans = [sorted((sg * box[j, 0], sg * box[j, 1])) for j, sg in terms]
                acc = 0.0
                for t, ((j, sg), (a, b)) in enumerate(zip(terms, spans)):
                    rest = spans[t + 1 :]
                    if rest:
                        lo_ = max(a, xv[k] - acc - sum(r[1] for r in rest))
                        hi_ = min(b, xv[k] - acc - sum(r[0] for r in rest))
                        c = lo_ + rng.random() * max(hi_ - lo_, 0.0)
                    else:
                        c = min(max(xv[k] - acc, a), b)
                    Q[n, j] = sg * c
                    acc += c
        return Q

    rows = slice(3, 6) if which == "r" else slice(0, 3)

    def F(Q):
        Jc = np.asarray(kinsens.jacobian(chain, Q))[:, rows, :][:, :, list(prep.cols)]
        return (np.einsum("nim,sm->nsi", Jc, B.signs * rho) ** 2).sum(axis=2)  # (n, nS)

    bad = 0
    for width in widths:
        c = lo0 + rng.random((nbox, len(idx))) * (hi0 - lo0)
        lo, hi = np.maximum(c - width / 2, lo0), np.minimum(c + width / 2, hi0)
        ub, low, cen, _ = B.boxes(lo, hi, np.ones((nbox, B.ns), dtype=bool), -np.inf)
        for b in range(nbox):
            Fs = F(configurations(lo[b] + rng.random((samples, len(idx))) * (hi[b] - lo[b])))
            tol = 1e-12 * Fs.max()
            bad += int((Fs > ub[b] + tol).sum())
            Fc = F(configurations(np.repeat(cen[b][None, :], samples, axis=0))).max(axis=1)
            bad += int((low[b] > Fc + tol).sum())
    return bad, prep


# looser tolerances than the engine's, so that what is split off is large enough to be seen:
# columns' monomials (1e-4), Gram monomials (1e-4), a merge of three angles (residual 6e-3)
NEAR_CASES = [("r", (4, 12, 10)), ("p", (4, 12, 10)), ("r", (12, 4, 10)), ("p", (12, 4, 10)), ("r", (12, 12, 2))]


def near_tolerances(col, gram, merge):
    """The engine's configuration with the near identities' tolerances 10**-col, 10**-gram, 10**-merge."""
    from fractions import Fraction

    return SearchConfig(near_column_rtol=Fraction(1, 10**col), near_gram_rtol=Fraction(1, 10**gram),
                        near_merge_rtol=Fraction(1, 10**merge))


@pytest.mark.parametrize("which,tolerances", NEAR_CASES)
def test_near_identities_slack_makes_the_bounds_hold_for_the_exact_model(which, tolerances):
    config = near_tolerances(*tolerances)
    chain = cs.near_parallel("1e-3", roll=which == "r")
    bad, prep = _near_violations(chain, which, np.random.default_rng(0), config=config)
    assert bad == 0
    if tolerances[2] == 2:
        # the three pitch angles searched as one, 6e-3 apart from a function of their sum
        assert prep.searched == ("q_lift",) and prep.merged == ((1, ((2, 1), (3, 1))),)
        assert max(prep.near.pair_constants) > 1e-3


@pytest.mark.parametrize("which,tolerances", NEAR_CASES)
def test_without_its_slack_the_check_fails(which, tolerances):
    # the mutation check: the same bounder without the slack is caught on every case
    config = near_tolerances(*tolerances)
    chain = cs.near_parallel("1e-3", roll=which == "r")
    bad, _ = _near_violations(chain, which, np.random.default_rng(0), slack=False, config=config)
    assert bad > 0


def test_a_preparation_under_other_tolerances_is_not_reused():
    # the caches key on the configuration: looser tolerances give another preparation, and the
    # engine's own is unchanged by having made it
    chain = cs.near_parallel("1e-3", roll=True)
    moving = tuple(r > 0 for r in chain.rho(None))
    default = G.prepare_index(chain, "r", moving)
    loose = G.prepare_index(chain, "r", moving, config=near_tolerances(12, 12, 2))
    assert loose is not default and loose.merged != default.merged
    assert G.prepare_index(chain, "r", moving) is default
    assert G.prepare_index(chain, "r", moving, config=near_tolerances(12, 12, 2)) is loose


def test_near_identities_at_the_engines_tolerances():
    # SO-101-like decimals: the pitch axes merge with a residual of rounding size, the slack
    # is far below the certification tolerance, and the bounds hold
    chain = cs.near_parallel("0")
    bad, prep = _near_violations(chain, "r", np.random.default_rng(1))
    assert bad == 0 and prep.searched == ("q_lift",) and len(prep.merged[0][1]) == 2
    slack = prep.near_slack(chain, np.asarray(chain.ranges, dtype=float))
    assert slack.max() <= 1e-11


def test_harmonics_split_off_include_cancellations_the_monomials_hide():
    # 1 - 2 (1 + eps) sin^2 is (1 + eps) cos(2x) - eps: its monomials are large, its constant
    # harmonic tiny; dropped, with the bound eps, and what is kept equals the rest exactly
    from fractions import Fraction

    from kinsens.analysis.worstcase import near

    eps = sympy.Rational(1, 10**20)
    e = 1 - 2 * (1 + eps) * sympy.sin(x) ** 2 + sympy.Rational(3, 7) * sympy.sin(x) * sympy.cos(y)
    rg = near.make_ring([e], DEFAULT_CONFIG)
    p = near.reduce(rg, near.to_ring(rg, [e])[0])
    assert len(near.split_small(rg, p, Fraction(1, 10**12))[0]) == len(p)  # no monomial is small
    kept, total = near.split_small_harmonics(rg, p, Fraction(1, 10**12))
    assert total == Fraction(1, 10**20)
    assert sympy.expand(near.to_expr(rg, kept) - e - eps) == 0
