"""Near identities of the Gram entries: terms too small to matter split off with a proven slack.

A chain whose constants are not small closed forms (a URDF's ``1.5708``, a
``rpy`` of 0.3 rad about an oblique axis) holds them as exact 40-digit
decimal rationals (:func:`kinsens.model.transforms.simp`).  Its rotations are
then orthogonal only to about 1e-40, and axes that are parallel on the
drawing (SO-101's three pitch axes) only to the digits of the file (4e-15
rad there).  The identities the exact engine relies on then fail by that much:
``|z|^2 = 1``, "the Gram matrix holds ``q2 + q3 + q4`` only", "the columns do
not depend on this variable".  Their residues keep every monomial of the
entries alive (SO-101's position columns: 54-81 monomials each, 1e-60 to 1e-13
of the largest for most), the expressions exceed the symbolic caps, and the
search falls back to the Gram matrix formed in interval arithmetic from the
columns, where the dependency problem leaves gaps of 1e-2.

Here every step is exact on rationals, and what is dropped is bounded:

1. the active columns ``c_i`` become polynomials over their sines and
   cosines (a graph walk, not ``sympy.expand``) and each entry is split into
   ``a_i + r_i``: ``r_i`` the trig-only monomials whose absolute coefficients
   sum to at most :attr:`~SearchConfig.near_column_rtol` of the column's largest coefficient
   (``|r_i[k]| <= e_ik``, the sum, since ``|cos|, |sin| <= 1``);
2. the Gram entries ``a_i . a_j`` are formed in the polynomial ring and reduced
   modulo ``cos^2 + sin^2 = 1`` (the canonical remainder of :mod:`.trig`), and
   their trig-only monomials summing to at most :attr:`~SearchConfig.near_gram_rtol` of
   ``sqrt(B_ii B_jj)`` (``B_ii`` the absolute coefficient sum of the diagonal
   entry) are dropped (``d_ij``, bounded by their sum);
3. a pair of angles the entries hold nearly only as a sum or a difference is
   merged when the residual ``M(u, v) - M(u + s v, 0)`` (exact, reduced) sums
   to at most :attr:`~SearchConfig.near_merge_rtol` of that scale.

With ``M`` the exact Gram matrix and ``f`` the searched entries,
``|M_ij(q) - f_ij(q)| <= s_ij`` everywhere in the travels, where
``s_ij = sum_k (A_ik e_jk + e_ik A_jk + e_ik e_jk) + 2 |d_ij| + sum |residuals|``
and ``A_ik`` encloses ``|a_i[k]|`` over the box (interval arithmetic, at the
start of the search: the only term that depends on the travels).  The factor
2 on ``d`` covers the polygon bound, formed from the columns ``a_i`` rather
than from ``f``.  The bounders add ``sum_ij |coef_sij| s_ij`` to every upper
bound of ``F_s`` and subtract it from every lower one; the value reported is
still sigma at the returned configuration.  Monomials holding a prismatic
variable, a parameter or a square root are never dropped, so every slack but
``A`` is a number independent of the travels and of the parameters' values
(:class:`NearSlack`).  The tolerances and caps are fields of
:class:`~kinsens.analysis.worstcase.config.SearchConfig`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache
from typing import Any

import numpy as np
import sympy
from sympy.polys.domains import QQ
from sympy.polys.rings import PolyElement, PolyRing

from kinsens.analysis.worstcase.config import SearchConfig
from kinsens.analysis.worstcase.trig import expandable, expanded_terms, harmonics, pythagorean_terms
from kinsens.core.interval import Interval, IntervalProgram
from kinsens.model.chain import Chain

__all__ = [
    "NotRing",
    "Ring",
    "NearGram",
    "NearSlack",
    "has_long_rationals",
    "make_ring",
    "to_ring",
    "reduce",
    "abs_sum",
    "largest",
    "split_small",
    "split_small_harmonics",
    "round_long",
    "to_expr",
    "float_up",
    "near_gram",
    "merge_residual",
]


class NotRing(Exception):
    """An expression is not a polynomial over the sines, cosines, square roots and symbols taken."""


def has_long_rationals(exprs: Iterable[sympy.Expr], config: SearchConfig) -> bool:
    """Whether a rational with a numerator or denominator of :attr:`~SearchConfig.long_rational`
    or more occurs in *exprs* (constants held as 40-digit decimals, :func:`kinsens.model.transforms.simp`)."""
    big = config.long_rational
    for e in exprs:
        for r in e.atoms(sympy.Rational):
            if abs(r.p) >= big or r.q >= big:
                return True
    return False


@dataclass
class Ring:
    """The polynomial ring of some expressions: ``cos a_1 .. cos a_n, sin a_1 .. sin a_n``, the square
    roots of integers, then the other symbols (joint displacements, parameters)."""

    ring: PolyRing
    angles: tuple[sympy.Expr, ...]
    surds: tuple[int, ...]
    symbols: tuple[sympy.Symbol, ...]
    #: the sympy atom of every generator, in order
    atoms: tuple[sympy.Expr, ...]
    #: the angle formulas applied to the expressions' sines and cosines before they were read
    expanded: dict[sympy.Expr, sympy.Expr]

    @property
    def n(self) -> int:
        return len(self.angles)

    def trig_only(self, mon: tuple[int, ...]) -> bool:
        """Whether monomial *mon* holds only sines and cosines (so it is at most 1 in magnitude)."""
        return not any(mon[2 * self.n :])


def make_ring(exprs: Sequence[sympy.Expr], config: SearchConfig) -> Ring:
    """The ring of *exprs* (sines and cosines whose arguments :func:`~kinsens.analysis.worstcase.trig.expandable`
    accepts split by the angle formulas first, as in :func:`kinsens.analysis.worstcase.trig.canonical`)."""
    atoms: set[sympy.Expr] = set()
    for e in exprs:
        atoms |= e.atoms(sympy.sin, sympy.cos)
    expanded = {a: sympy.expand_trig(a) for a in atoms if expandable(a.args[0], config)}
    angles: set[sympy.Expr] = set()
    surds: set[int] = set()
    symbols: set[sympy.Symbol] = set()
    for e in exprs:
        e = e.xreplace(expanded)
        trig = {a: sympy.Dummy() for a in e.atoms(sympy.sin, sympy.cos)}
        angles |= {a.args[0] for a in trig}
        for p in e.atoms(sympy.Pow):
            if p.base.is_Integer and p.exp == sympy.S.Half:
                surds.add(int(p.base))
            elif not (p.exp.is_Integer and p.exp > 0) and p.free_symbols:
                raise NotRing
        # the symbols outside the sines and cosines (displacements, parameters) are generators too
        symbols |= e.xreplace(trig).free_symbols - set(trig.values())
    ang = tuple(sorted(angles, key=sympy.default_sort_key))
    srd = tuple(sorted(surds))
    sym = tuple(sorted(symbols, key=sympy.default_sort_key))
    gen_atoms = (*[sympy.cos(a) for a in ang], *[sympy.sin(a) for a in ang], *[sympy.sqrt(k) for k in srd], *sym)
    names = [sympy.Dummy(f"g{k}") for k in range(len(gen_atoms))] or [sympy.Dummy("g")]
    R = PolyRing(names, QQ)
    return Ring(R, ang, srd, sym, gen_atoms, expanded)


def to_ring(rg: Ring, exprs: Sequence[sympy.Expr]) -> list[PolyElement]:
    """*exprs* as elements of *rg*, read node by node over their shared subexpressions (exact).

    Much faster than ``sympy.expand`` on products of transforms: SO-101's
    position columns, 15 entries, took 0.04 s where expanding them took 3.4 s.
    """
    R = rg.ring
    gens = R.gens if rg.atoms else ()
    index = {a: g for a, g in zip(rg.atoms, gens)}
    memo: dict[sympy.Expr, PolyElement] = {}

    def conv(e: sympy.Expr) -> PolyElement:
        hit = memo.get(e)
        if hit is not None:
            return hit
        g = index.get(e)
        if g is not None:
            r = g
        elif e.is_Rational:
            r = R(QQ(int(e.p), int(e.q)))
        elif e.is_Add:
            r = R.zero
            for a in e.args:
                r = r + conv(a)
        elif e.is_Mul:
            r = R.one
            for a in e.args:
                r = r * conv(a)
        elif e.is_Pow and e.exp.is_Integer and e.exp > 0:
            r = conv(e.base) ** int(e.exp)
        else:
            raise NotRing
        memo[e] = r
        return r

    return [conv(e.xreplace(rg.expanded)) for e in exprs]


def reduce(rg: Ring, p: PolyElement) -> PolyElement:
    """The canonical remainder of *p* modulo ``cos^2 + sin^2 - 1`` of every angle (lex, cosines
    first: every ``cos^k``, ``k >= 2``, is ``cos^(k mod 2) (1 - sin^2)^(k // 2)``) and ``r^2 = k``
    for the square roots: that of :func:`kinsens.analysis.worstcase.trig.pythagorean_remainder`
    (the same loop, :func:`~kinsens.analysis.worstcase.trig.pythagorean_terms`)."""
    n = rg.n
    squares = {2 * n + s: base for s, base in enumerate(rg.surds)}
    out = pythagorean_terms(p.items(), n, squares, QQ)
    return rg.ring.from_dict({m: c for m, c in out.items() if c})


def abs_sum(rg: Ring, p: PolyElement, trig_only: bool = True) -> Fraction:
    """Sum of the absolute coefficients of *p*'s (trig-only) monomials, exact."""
    total = Fraction(0)
    for mon, c in p.items():
        if not trig_only or rg.trig_only(mon):
            total += abs(Fraction(int(c.numerator), int(c.denominator)))
    return total


def largest(rg: Ring, polys: Iterable[PolyElement]) -> Fraction:
    """The largest absolute trig-only coefficient of *polys*."""
    best = Fraction(0)
    for p in polys:
        for mon, c in p.items():
            if rg.trig_only(mon):
                v = abs(Fraction(int(c.numerator), int(c.denominator)))
                if v > best:
                    best = v
    return best


def split_small(rg: Ring, p: PolyElement, budget: Fraction) -> tuple[PolyElement, Fraction]:
    """*p* without its smallest trig-only monomials, as many as sum to at most *budget* in absolute
    coefficients, and that sum (which bounds what was dropped everywhere: ``|cos|, |sin| <= 1``)."""
    if budget <= 0:
        return p, Fraction(0)
    cand = sorted(((abs(Fraction(int(c.numerator), int(c.denominator))), mon) for mon, c in p.items() if rg.trig_only(mon)))
    total = Fraction(0)
    drop: list[tuple[int, ...]] = []
    for v, mon in cand:
        if total + v > budget:
            break
        total += v
        drop.append(mon)
    if not drop:
        return p, Fraction(0)
    gone = set(drop)
    return rg.ring.from_dict({m: c for m, c in p.items() if m not in gone}), total


@lru_cache(maxsize=None)
def _harmonic_parts(a: int, b: int) -> tuple[tuple[tuple[int, int], Any], ...]:
    """``cos^a sin^b`` of one angle as ``sum c_(h, kind) cos(h x) or sin(h x)`` (kind 0: cos, 1: sin):
    the product-to-sum identities, exact (QQ).  The coefficients' absolute sum is at most 1."""
    out = []
    for h, C, S in harmonics(a, b):
        if C != 0:
            out.append(((h, 0), QQ(int(C.p), int(C.q))))
        if S != 0 and h != 0:
            out.append(((h, 1), QQ(int(S.p), int(S.q))))
    return tuple(out)


def _harmonic_basis(rg: Ring, i: int, h: int, kind: int) -> PolyElement:
    """``cos(h a_i)`` (kind 0) or ``sin(h a_i)`` (kind 1) in the ring (Chebyshev recurrences)."""
    R = rg.ring
    c, s = R.gens[i], R.gens[rg.n + i]
    prev, cur = (R.one, c) if kind == 0 else (R.zero, s)
    if h == 0:
        return R.one if kind == 0 else R.zero
    for _ in range(h - 1):
        prev, cur = cur, 2 * c * cur - prev
    return cur


def split_small_harmonics(rg: Ring, p: PolyElement, budget: Fraction) -> tuple[PolyElement, Fraction]:
    """*p* without its smallest trig-only harmonics, as many as sum to at most *budget* in absolute
    coefficients, and that sum.

    *p* is written in the basis of products of ``cos(h a_i)``, ``sin(h a_i)`` (exact product-to-sum
    identities per monomial, every basis function at most 1 in magnitude); the smallest terms
    whose monomials hold no displacement, parameter or square root are dropped, and the kept
    polynomial is ``reduce(p - dropped)``, equal to *p* minus a function bounded by the sum.  A
    cancellation the monomials hide (``c_1 cos^2 + c_2 sin^2`` with ``c_1 - c_2`` tiny: a tiny
    ``cos 2a``) is dropped too, which the nested harmonic form would otherwise keep.
    """
    if budget <= 0 or not p:
        return p, Fraction(0)
    n = rg.n
    H: dict[tuple[Any, ...], Any] = {}
    for mon, c in p.items():
        rest = mon[2 * n :]
        if any(rest):
            continue  # never dropped: not expanded
        acc: list[tuple[tuple[Any, ...], Any]] = [((), c)]
        for i in range(n):
            parts = _harmonic_parts(mon[i], mon[n + i])
            acc = [(key + (hk,), v * w) for key, v in acc for hk, w in parts]
        for key, v in acc:
            H[key] = H[key] + v if key in H else v
    cand = sorted((abs(Fraction(int(v.numerator), int(v.denominator))), key) for key, v in H.items() if v)
    total = Fraction(0)
    drop: list[tuple[Any, ...]] = []
    for v, key in cand:
        if total + v > budget:
            break
        total += v
        drop.append(key)
    if not drop:
        return p, Fraction(0)
    R = rg.ring
    basis: dict[tuple[int, int, int], PolyElement] = {}
    dropped = R.zero
    for key in drop:
        term = R(H[key])
        for i, (h, kind) in enumerate(key):
            if h or kind:
                b = basis.get((i, h, kind))
                if b is None:
                    b = basis[(i, h, kind)] = _harmonic_basis(rg, i, h, kind)
                term = term * b
        dropped = dropped + term
    return reduce(rg, p - dropped), total


def round_long(rg: Ring, p: PolyElement, config: SearchConfig) -> tuple[PolyElement, Fraction]:
    """*p* with its long-rational trig-only coefficients (:attr:`~SearchConfig.long_rational`)
    rounded to :attr:`~SearchConfig.round_bits` significant bits (dyadic rationals: their products
    then cost what short numbers do), and the sum of the rounding errors."""
    big, bits = config.long_rational, config.round_bits
    out: dict[tuple[int, ...], Any] = {}
    err = Fraction(0)
    for mon, c in p.items():
        num, den = int(c.numerator), int(c.denominator)
        if rg.trig_only(mon) and (abs(num) >= big or den >= big):
            shift = bits - (abs(num).bit_length() - den.bit_length())
            # nearest integer of c * 2**shift (floor division rounds half up; any rounding would do)
            r = (2 * num * 2**shift + den) // (2 * den) if shift >= 0 else (2 * num + den * 2**-shift) // (2 * den * 2**-shift)
            new = Fraction(r, 2**shift) if shift >= 0 else Fraction(r * 2**-shift)
            err += abs(Fraction(num, den) - new)
            if new:
                out[mon] = QQ(new.numerator, new.denominator)
        else:
            out[mon] = c
    return rg.ring.from_dict(out), err


def to_expr(rg: Ring, p: PolyElement) -> sympy.Expr:
    """*p* as a sympy expression in the generators' atoms (a sum of monomials)."""
    terms = []
    for mon, c in sorted(p.items()):
        terms.append(sympy.Mul(sympy.Rational(int(c.numerator), int(c.denominator)),
                               *[a**e for a, e in zip(rg.atoms, mon) if e]))
    return sympy.Add(*terms)


def float_up(x: Fraction) -> float:
    """The smallest double at or above the non-negative rational *x* (a rigorous float bound)."""
    if x <= 0:
        return 0.0
    f = float(x)
    return f if Fraction(f) >= x else float(np.nextafter(f, np.inf))


@dataclass
class NearGram:
    """The cleaned Gram entries of a set of columns and the bounds of what was split off."""

    #: (i, j) -> the searched entry (sympy), or None where a cap was hit
    gram: dict[tuple[int, int], sympy.Expr | None]
    #: i -> the kept column a_i (3 sympy entries)
    columns: dict[int, tuple[sympy.Expr, ...]]
    #: i -> per entry, a float bound of the split-off part r_i (at or above the exact sum)
    column_errors: dict[int, tuple[float, float, float]]
    #: (i, j) -> float bound of the Gram entry's dropped monomials
    dropped: dict[tuple[int, int], float]
    #: (i, j) -> sqrt(B_ii B_jj), the scale of the merge test (exact-ish float)
    scale: dict[tuple[int, int], float]
    rg: Ring
    #: (i, j) -> the reduced ring element of the searched entry (for the merge test)
    polys: dict[tuple[int, int], PolyElement]
    #: monomials of the kept columns, all entries (the size the symbolic cap reads)
    column_terms: int = 0

    @property
    def changed(self) -> bool:
        """Whether anything was split off (else the exact entries are these ones)."""
        return any(any(e) for e in self.column_errors.values()) or any(self.dropped.values())


def near_gram(columns: Mapping[int, Sequence[sympy.Expr]], config: SearchConfig,
              deadline: float = math.inf) -> NearGram | None:
    """Cleaned Gram entries of *columns* (index -> 3 exact entries), or None when they are not
    polynomials over their sines, cosines, square roots of integers and symbols (nested radicals,
    negative powers: the exact path then), when the estimate of their expanded terms
    (:func:`~kinsens.analysis.worstcase.trig.expanded_terms`) exceeds
    :attr:`~SearchConfig.max_ring_terms`, or past *deadline* (``time.perf_counter``).  The
    tolerances are :attr:`~SearchConfig.near_column_rtol` and :attr:`~SearchConfig.near_gram_rtol`."""
    column_rtol, gram_rtol = config.near_column_rtol, config.near_gram_rtol
    idx = sorted(columns)
    flat = [e for i in idx for e in columns[i]]
    total = 0
    for e in flat:
        total += expanded_terms(e, config.max_ring_terms)
        if total > config.max_ring_terms:
            return None
    try:
        rg = make_ring(flat, config)
        polys = to_ring(rg, flat)
    except (NotRing, sympy.PolynomialError):
        return None
    kept: dict[int, list[PolyElement]] = {}
    errs: dict[int, tuple[float, float, float]] = {}
    for n, i in enumerate(idx):
        col = polys[3 * n : 3 * n + 3]
        budget = column_rtol * largest(rg, col)
        parts = [split_small(rg, p, budget) for p in col]
        rounded = [round_long(rg, p, config) for p, _ in parts]
        kept[i] = [p for p, _ in rounded]
        errs[i] = tuple(float_up(s + r) for (_, s), (_, r) in zip(parts, rounded))  # type: ignore[assignment]
    gram: dict[tuple[int, int], sympy.Expr | None] = {}
    red: dict[tuple[int, int], PolyElement] = {}
    for a, i in enumerate(idx):
        for j in idx[a:]:
            if time.perf_counter() > deadline:
                return None
            if sum(len(kept[i][k]) * len(kept[j][k]) for k in range(3)) > config.max_ring_products:
                gram[(i, j)] = None
                continue
            g = kept[i][0] * kept[j][0] + kept[i][1] * kept[j][1] + kept[i][2] * kept[j][2]
            red[(i, j)] = reduce(rg, g)
    diag = {i: abs_sum(rg, red[(i, i)]) for i in idx if (i, i) in red}
    dropped: dict[tuple[int, int], float] = {}
    scale: dict[tuple[int, int], float] = {}
    for (i, j), g in list(red.items()):
        s = math.sqrt(float(diag.get(i, 0)) * float(diag.get(j, 0)))
        scale[(i, j)] = s
        g2, d = split_small_harmonics(rg, g, gram_rtol * Fraction(s))
        red[(i, j)] = g2
        dropped[(i, j)] = float_up(d)
        gram[(i, j)] = to_expr(rg, g2)
    cols = {i: tuple(to_expr(rg, p) for p in kept[i]) for i in idx}
    terms = sum(len(p) for i in idx for p in kept[i])
    return NearGram(gram, cols, errs, dropped, scale, rg, red, terms)


def merge_residual(ng: NearGram, u: sympy.Symbol, v: sympy.Symbol, sign: int,
                   config: SearchConfig) -> dict[tuple[int, int], float] | None:
    """Per entry, a bound of ``f(u, v) - f(u + sign v, 0)`` (the absolute coefficient sum of its exact
    reduced form) when every one is trig-only and at most :attr:`~SearchConfig.near_merge_rtol` of
    the entry's scale; else None.

    ``u`` and ``v`` must be angles of the ring by themselves (joint variables in sines and cosines).
    """
    rg = ng.rg
    try:
        a, b = rg.angles.index(u), rg.angles.index(v)
    except ValueError:
        return None
    n = rg.n
    R = rg.ring
    G = R.gens
    cu, su, cv, sv = G[a], G[n + a], G[b], G[n + b]
    out: dict[tuple[int, int], float] = {}
    for key, g in ng.polys.items():
        if not any(m[a] or m[n + a] or m[b] or m[n + b] for m in g.keys()):
            out[key] = 0.0
            continue
        # the residual: g - g(u + s v, 0); g(u, 0) taken first, then u moved
        at0 = g.compose([(cv, R.one), (sv, R.zero)])
        moved = at0.compose([(cu, cu * cv - sign * su * sv), (su, su * cv + sign * cu * sv)])
        res = reduce(rg, g - moved)
        if any(not rg.trig_only(m) for m in res.keys()):
            return None
        s = abs_sum(rg, res)
        if s > config.near_merge_rtol * Fraction(ng.scale.get(key, 0.0)):
            return None
        out[key] = float_up(s)
    return out


@dataclass(frozen=True)
class NearSlack:
    """What the near identities split off a symbolic Gram preparation, and the numbers that bound it.

    Attributes
    ----------
    program : IntervalProgram
        The kept columns' entries ``a_i`` (3 per active column, column by
        column) in the variables :attr:`variables`.
    variables : tuple of str
        The program's inputs (variables of the chain, sorted by name).
    column_errors : tuple of (float, float, float)
        Per active column, per entry, a bound of its split-off part ``|r_i[k]| <= e_ik``
        (units of the columns).
    pair_constants : tuple of float
        Per Gram pair, the slack that does not depend on the travels: twice the
        bound of the Gram entry's dropped monomials plus the merge residuals
        (units of the Gram entries).
    """

    program: IntervalProgram = field(compare=False, repr=False)
    variables: tuple[str, ...]
    column_errors: tuple[tuple[float, float, float], ...]
    pair_constants: tuple[float, ...]

    def pair_slack(self, pairs: Sequence[tuple[int, int]], chain: Chain, box: np.ndarray) -> np.ndarray:
        """Per pair ``(a, b)`` of *pairs*, a proven bound of ``|M_ab - f_ab|`` over the travels *box*
        (n, 2), SI: the exact Gram entry against the searched one.

        ``M_ab = a_a.a_b + a_a.r_b + r_a.a_b + r_a.r_b`` with ``|r_a[k]| <= e_ak`` and
        ``|a_a[k]| <= A_ak`` (the kept entries enclosed over the box), so the column part is at
        most ``sum_k A_ak e_bk + e_ak A_bk + e_ak e_bk``; the Gram entries' dropped monomials and
        the merge residuals are bounded by numbers (:attr:`pair_constants`).

        Returns
        -------
        ndarray, shape (len(pairs),)
        """
        m = len(self.column_errors)
        X = [Interval(np.array([box[chain.variables.index(v), 0]]), np.array([box[chain.variables.index(v), 1]]))
             for v in self.variables]
        with np.errstate(all="ignore"):
            out = self.program(*X, shape=(1,))
        A = np.array([max(abs(float(o.lo[0])), abs(float(o.hi[0]))) for o in out]).reshape(m, 3)
        A = np.where(np.isnan(A), np.inf, A)
        e = np.array(self.column_errors, dtype=float).reshape(m, 3)
        res = np.empty(len(pairs))
        for p, (a, b) in enumerate(pairs):
            col = float((A[a] * e[b] + e[a] * A[b] + e[a] * e[b]).sum())
            # (nine products and sums of non-negative doubles, and one more sum: within 12 ulps)
            res[p] = (float(np.nextafter((col + self.pair_constants[p]) * (1 + 16 * 2.0**-53), np.inf))
                      if col or self.pair_constants[p] else 0.0)
        return res
