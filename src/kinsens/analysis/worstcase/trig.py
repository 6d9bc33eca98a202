"""Trigonometric polynomials: canonical forms modulo ``sin^2 + cos^2 = 1`` and harmonic forms.

The Gram entries of a chain's columns are polynomials in the sines and cosines
of its angles, in its displacements and in its parameters.  This module holds
their algebra, with every step bounded by the caps of a
:class:`~kinsens.analysis.worstcase.config.SearchConfig`:

* :func:`canonical` (and the public :func:`trig_canonical`): the remainder
  modulo ``cos^2 + sin^2 - 1`` of every angle, in lex order with cosines first,
  a Groebner basis, so identities cancel; :func:`pythagorean_terms` is the one
  reduction loop, used here and by the near identities' ring
  (:func:`kinsens.analysis.worstcase.near.reduce`);
* :func:`poly`: ``sympy.Poly`` with square roots of integers taken as
  generators (sympy's generic domain runs some 40x slower);
* :func:`harmonics` and :func:`nested`: products of powers as sums of
  ``cos(h x)``, ``sin(h x)`` and the nested harmonic form, where every
  variable occurs in few places, for tighter interval enclosures
  (:func:`compile_nested`);
* :func:`surely_nonzero`: a cheap test that an expression is not identically zero
  (the zero test by expansion is :func:`kinsens.model.transforms.is_zero_by_expansion`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import sympy

from kinsens.model.transforms import expanded_terms
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG, SearchConfig
from kinsens.core.interval import Interval, IntervalProgram, compile_intervals
from kinsens.model.chain import Chain

__all__ = [
    "TooLarge",
    "canonical",
    "canonical_or_none",
    "compile_nested",
    "count_exceeds",
    "expandable",
    "expanded_terms",
    "harmonics",
    "nested",
    "poly",
    "pythagorean_remainder",
    "pythagorean_terms",
    "surely_nonzero",
    "trig_canonical",
]


class TooLarge(Exception):
    """A symbolic step would exceed its size cap (the numeric path is used instead)."""


def expandable(arg: sympy.Expr, config: SearchConfig) -> bool:
    """Whether ``expand_trig`` of ``sin(arg)`` stays small: few terms, small integer multiples
    (:attr:`~SearchConfig.max_trig_sum`, :attr:`~SearchConfig.max_trig_multiple`)."""
    terms = sympy.Add.make_args(arg)
    if len(terms) > config.max_trig_sum:
        return False
    top = config.max_trig_multiple
    for t in terms:
        c, _ = t.as_coeff_Mul()
        if c.is_Integer and abs(int(c)) > top:
            return False
        if c.is_Rational and not c.is_Integer and (abs(c.p) > top or c.q > top):
            return False
    return True


def count_exceeds(exprs: Iterable[sympy.Expr], factor: float, limit: float) -> bool:
    """Whether ``sum(count_ops(e)) * factor > limit``, counted until it does (count_ops is slow on
    long entries)."""
    total = 0
    for e in exprs:
        total += sympy.count_ops(e)
        if total * factor > limit:
            return True
    return False


def canonical(e: sympy.Expr, config: SearchConfig) -> sympy.Expr:
    """Canonical form of *e* modulo ``sin^2 + cos^2 = 1``, or :class:`TooLarge` when a size cap is hit.

    Every step is bounded before it runs: angle formulas are applied only to
    sines and cosines of short sums with small multiples (:func:`expandable`;
    others stay atoms, with their own relation), the number of terms of the
    expansion is estimated first (:attr:`~SearchConfig.max_canonical_terms`),
    and the number of angles is capped (:attr:`~SearchConfig.max_angles`).
    """
    cap = config.max_canonical_terms
    atoms = e.atoms(sympy.sin, sympy.cos)
    small = {a: sympy.expand_trig(a) for a in atoms if expandable(a.args[0], config)}
    for x in small.values():
        if expanded_terms(x, cap) > cap:
            raise TooLarge
    e = e.xreplace(small)
    if expanded_terms(e, cap) > cap:
        raise TooLarge
    angles = sorted({a.args[0] for a in e.atoms(sympy.sin, sympy.cos)}, key=sympy.default_sort_key)
    if not angles:
        return sympy.expand(e)
    if len(angles) > config.max_angles:
        raise TooLarge
    sines = [sympy.sin(a) for a in angles]
    cosines = [sympy.cos(a) for a in angles]
    try:
        # expanded in a polynomial ring over the trig atoms (much faster than sympy.expand)
        p, surds = poly(e, [*cosines, *sines])
    except sympy.PolynomialError:
        return sympy.expand(e)
    if any(c.has(*cosines, *sines) for c in p.coeffs()):
        return sympy.expand(e)
    squares = {2 * len(angles) + k: int(surds[d].base) for k, d in enumerate(p.gens[2 * len(angles):])}
    return pythagorean_remainder(p, len(angles), squares).as_expr().xreplace(surds)


def canonical_or_none(e: sympy.Expr, config: SearchConfig) -> sympy.Expr | None:
    """:func:`canonical` of *e*, or None when a size cap is hit (a symmetry is then not claimed)."""
    try:
        return canonical(e, config)
    except TooLarge:
        return None


def pythagorean_terms(
    terms: Iterable[tuple[tuple[int, ...], Any]], n: int, squares: Mapping[int, int], convert: Callable[[int], Any]
) -> dict[tuple[int, ...], Any]:
    """The remainder of a polynomial modulo ``cos^2 + sin^2 - 1`` of *n* angles, monomial by monomial.

    Parameters
    ----------
    terms : iterable of (exponents, coefficient)
        The polynomial's monomials; the exponents list the generators
        ``cos a_1 .. cos a_n, sin a_1 .. sin a_n`` first, then any others.
    n : int
        Number of angles.
    squares : mapping int -> int
        Index of a generator standing for ``sqrt(k)`` -> ``k`` (``r**2 = k``).
    convert : callable
        An integer as an element of the coefficients' domain.

    Returns
    -------
    dict
        Exponents -> coefficient of the remainder (zero coefficients included).

    Notes
    -----
    Lex order with cosines first: every ``cos^k`` with ``k >= 2`` is
    ``cos^(k mod 2) (1 - sin^2)^(k // 2)`` (binomially).  The relations have
    coprime leading terms, so they are a Groebner basis and this remainder,
    that of ``sympy.reduced``, is canonical.
    """
    out: dict[tuple[int, ...], Any] = {}
    for mon, coeff in terms:
        partial: list[tuple[list[int], Any]] = [(list(mon), coeff)]
        for i in range(n):
            k = mon[i] // 2
            if not k:
                continue
            nxt = []
            for m, c in partial:
                for j in range(k + 1):
                    m2 = list(m)
                    m2[i] = mon[i] % 2
                    m2[n + i] += 2 * j
                    nxt.append((m2, c * convert((-1) ** j * math.comb(k, j))))
            partial = nxt
        for m, c in partial:
            for g, base in squares.items():
                if m[g] >= 2:
                    c = c * convert(base ** (m[g] // 2))
                    m[g] %= 2
            key = tuple(m)
            out[key] = out[key] + c if key in out else c
    return out


def pythagorean_remainder(p: sympy.Poly, n: int, squares: Mapping[int, int] | None = None) -> sympy.Poly:
    """Remainder of *p* (generators ``cos a_1 .. cos a_n, sin a_1 .. sin a_n``, then others) modulo
    the ``cos^2 + sin^2 - 1`` (:func:`pythagorean_terms`); *squares* maps the index of a generator
    standing for ``sqrt(k)`` to ``k``."""
    dom = p.domain
    # native domain elements: no conversions
    out = pythagorean_terms(p.rep.to_dict().items(), n, dict(squares or {}), dom.convert)
    kept = {m: c for m, c in out.items() if c}
    size = len(p.gens)
    return sympy.Poly.new(type(p.rep).from_dict(kept or {(0,) * size: dom.zero}, size - 1, dom), *p.gens)


def trig_canonical(e: sympy.Expr, config: SearchConfig | None = None) -> sympy.Expr:
    """Canonical form of a polynomial in sines and cosines.

    Expands (``expand_trig`` splits sums of angles) and reduces modulo
    ``cos(a)^2 + sin(a)^2 - 1`` for every angle ``a`` (lex order, cosines
    first: a Groebner basis, so the remainder is canonical and identities such
    as ``l^2 sin^2 + l^2 cos^2 = l^2`` cancel).  Tightens the interval bounds;
    the value is mathematically unchanged.  Bounded: an expression whose
    expansion would exceed the size caps of *config* (default
    :data:`~kinsens.analysis.worstcase.config.DEFAULT_CONFIG`:
    :attr:`~SearchConfig.simplify_max_ops`, :attr:`~SearchConfig.max_canonical_terms`,
    angle formulas only for multiples up to :attr:`~SearchConfig.max_trig_multiple`
    and sums of up to :attr:`~SearchConfig.max_trig_sum` terms) is returned unchanged.
    """
    config = DEFAULT_CONFIG if config is None else config
    if sympy.count_ops(e) > config.simplify_max_ops:
        return e  # too large to expand cheaply; bounds stay valid, only less tight
    try:
        return canonical(e, config)
    except TooLarge:
        return e


def surely_nonzero(e: sympy.Expr) -> bool:
    """Whether *e* is proven not identically zero by a rigorous interval evaluation at two fixed
    points (an enclosure that excludes 0); False proves nothing.  A cheap test before a
    canonical form: most candidate identities fail it."""
    names = sorted(e.free_symbols, key=sympy.default_sort_key)
    if not names:
        return bool(e != 0)
    try:
        program = compile_intervals([e], [n.name for n in names])
    except ValueError:
        return False
    for point in ((0.3141, 0.5772, 0.6931, 1.2021, 0.9159, 1.6180, 0.2718, 1.4142),
                  (1.0472, -0.4142, 2.2360, -1.7320, 0.1234, -0.9876, 1.9021, -0.5257)):
        vals = [Interval.point(np.array([point[k % len(point)] * (1 + k // len(point))])) for k in range(len(names))]
        with np.errstate(all="ignore"):
            (out,) = program(*vals, shape=(1,))
        if np.all(out.lo > 0) or np.all(out.hi < 0):
            return True
    return False


# ---------------------------------------------------------------------------
# polynomials over the trig atoms


def poly(e: sympy.Expr, gens: Sequence[sympy.Expr]) -> tuple[sympy.Poly, dict[sympy.Dummy, sympy.Expr]]:
    """``sympy.Poly(e, *gens)`` and the square roots of integers it took as generators.

    A coefficient holding ``sqrt(3)`` (60-degree twists) puts sympy in its generic
    ``EX`` domain, where products run some 40x slower (and an algebraic field
    converts each coefficient slower still): such square roots become extra
    generators (dummies appended to *gens*, returned with their values), so the
    domain stays rational.  Reduce ``r**2`` to its integer where a canonical
    form is needed (:func:`pythagorean_remainder`).
    """
    surds = sorted({a for a in e.atoms(sympy.Pow) if a.base.is_Integer and a.exp == sympy.S.Half},
                   key=sympy.default_sort_key)
    if surds:  # (tried first: building the EX polynomial only to discard it costs as much again)
        sub = {a: sympy.Dummy() for a in surds}
        alt = _expanded_poly(e.xreplace(sub), (*gens, *sub.values()))
        if not alt.domain.is_EX:
            return alt, {d: a for a, d in sub.items()}
    return _expanded_poly(e, tuple(gens)), {}


def _expanded_poly(e: sympy.Expr, gens: tuple[sympy.Expr, ...]) -> sympy.Poly:
    """``sympy.Poly(e, *gens)``, read term by term first: the entries here are mostly sums of
    monomials already, and sympy's expansion of them took 1.8 s of Jaco's 4.5 s preparation
    (0.1 s read as they are, the same polynomials); an entry that is not such a sum is expanded."""
    try:
        return sympy.Poly(e, *gens, expand=False)
    except sympy.PolynomialError:
        return sympy.Poly(e, *gens)


# ---------------------------------------------------------------------------
# harmonic forms


@lru_cache(maxsize=None)
def harmonics(a: int, b: int) -> tuple[tuple[int, sympy.Rational, sympy.Rational], ...]:
    """``cos(x)**a sin(x)**b`` as ``sum_h C_h cos(h x) + S_h sin(h x)``: the ``(h, C_h, S_h)``, exact."""
    half = sympy.Rational(1, 2)
    cur: dict[int, list[sympy.Expr]] = {0: [sympy.Integer(1), sympy.Integer(0)]}
    for kind in "c" * a + "s" * b:
        out: dict[int, list[sympy.Expr]] = {}

        def put(h: int, c: sympy.Expr, sn: sympy.Expr) -> None:
            if h < 0:  # cos(-h x) = cos(h x), sin(-h x) = -sin(h x)
                h, sn = -h, -sn
            slot = out.setdefault(h, [sympy.Integer(0), sympy.Integer(0)])
            slot[0] += c
            slot[1] += sn

        for h, (c, sn) in cur.items():
            if kind == "c":  # cos(hx) cos x, sin(hx) cos x
                put(h + 1, half * c, half * sn)
                put(h - 1, half * c, half * sn)
            else:  # cos(hx) sin x, sin(hx) sin x
                put(h + 1, -half * sn, half * c)
                put(h - 1, half * sn, -half * c)
        cur = out
    return tuple((h, c, sn) for h, (c, sn) in sorted(cur.items()) if c != 0 or sn != 0)


def _nested_terms(terms: dict[tuple[int, ...], sympy.Expr], trig: list[sympy.Symbol], lin: list[sympy.Symbol]) -> sympy.Expr:
    """The polynomial *terms* (exponents of cos, sin of each *trig* variable, then of each *lin*
    one -> coefficient) nested: harmonics of the first trig variable times nested rest, and
    Horner's scheme in the polynomial variables."""
    if not terms:
        return sympy.Integer(0)
    if trig:
        x = trig[0]
        groups: dict[tuple[int, int], dict[tuple[int, ...], sympy.Expr]] = {}
        for mon, coeff in terms.items():
            for h, c, sn in harmonics(mon[0], mon[1]):
                for kind, k in ((0, c), (1, sn)):
                    if k != 0 and not (h == 0 and kind == 1):
                        g = groups.setdefault((h, kind), {})
                        g[mon[2:]] = g.get(mon[2:], sympy.Integer(0)) + k * coeff
        out = []
        for (h, kind), inner in sorted(groups.items()):
            inner = {m: v for m, v in inner.items() if v != 0}
            if inner:
                atom = sympy.Integer(1) if h == 0 else (sympy.cos if kind == 0 else sympy.sin)(h * x)
                out.append(atom * _nested_terms(inner, trig[1:], lin))
        return sympy.Add(*out)
    if lin:
        d = lin[0]
        by_power: dict[int, dict[tuple[int, ...], sympy.Expr]] = {}
        for mon, coeff in terms.items():
            g = by_power.setdefault(mon[0], {})
            g[mon[1:]] = g.get(mon[1:], sympy.Integer(0)) + coeff
        res: sympy.Expr = sympy.Integer(0)
        for power in range(max(by_power), -1, -1):
            res = res * d + _nested_terms({m: v for m, v in by_power.get(power, {}).items() if v != 0}, [], lin[1:])
        return res
    return sympy.Add(*terms.values())


def nested(e: sympy.Expr, trig: Sequence[sympy.Symbol], lin: Sequence[sympy.Symbol]) -> sympy.Expr:
    """*e* (a polynomial in the sines and cosines of *trig* and in *lin*) in nested harmonic form
    (*e* itself when it is not such a polynomial).

    ``cos(x)**a sin(x)**b`` products become sums of ``cos(h x)``, ``sin(h x)``
    (exact product-to-sum identities), each harmonic of the first variable
    multiplies the nested form of its coefficient, and linear variables go by
    Horner's scheme.  Every variable then occurs in few places, so interval
    enclosures are tighter (about 2x for the position Gram matrices of
    revolute arms); the value is the same.
    """
    gens = [f(x) for x in trig for f in (sympy.cos, sympy.sin)] + list(lin)
    if not gens or not e.free_symbols:
        return e
    try:
        P, surds = poly(e, gens)
    except sympy.PolynomialError:
        return e
    if any(not g.is_number for g in P.coeffs()):
        return e  # other functions of the variables in the coefficients: left as they are
    return _nested_terms(dict(P.terms()), list(trig), [*lin, *surds]).xreplace(surds)


def compile_nested(exprs: Sequence[sympy.Expr], searched: Sequence[str], chain: Chain,
                   syms: Mapping[str, sympy.Symbol], deadline: float) -> IntervalProgram:
    """The interval program of *exprs* in nested harmonic form (:func:`nested`) or as they are,
    whichever is shorter (nesting pays where entries are long products, as in the position
    Gram matrices of arms; short multilinear entries gain nothing).  Past *deadline*
    (``time.perf_counter``, the preparation's share of the time cap) the expressions are
    compiled as they are.  The program's inputs are the *searched* variables, in order."""
    trig = [syms[v] for v in searched if chain.stages[chain.variables.index(v)].joint == "revolute"]
    lin = [syms[v] for v in searched if chain.stages[chain.variables.index(v)].joint != "revolute"]
    plain = compile_intervals(exprs, searched)
    forms = []
    for e in exprs:
        if time.perf_counter() > deadline:
            return plain
        forms.append(nested(e, trig, lin))
    program = compile_intervals(forms, searched)
    return program if program.size < plain.size else plain
