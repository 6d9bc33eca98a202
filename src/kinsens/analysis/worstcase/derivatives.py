"""Exact derivatives of the column and Gram entries, without sympy's generic machinery.

* :func:`dag_diff`: node by node over the expressions' shared subexpressions
  (the columns of a long chain: a few hundred distinct nodes, tens of thousands
  in their expanded trees);
* :func:`trig_diff`: in a polynomial ring over the sines and cosines (the
  canonical Gram entries), the chain rule on the trig atoms.

Both are equal to :func:`sympy.diff` as functions (tested), not term by term.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import sympy

from kinsens.analysis.worstcase.trig import poly

__all__ = ["dag_diff", "trig_diff"]


@lru_cache(maxsize=4096)
def _trig_ring(e: sympy.Expr) -> tuple[sympy.Poly, tuple[tuple[sympy.Expr, sympy.Dummy], ...], dict[sympy.Dummy, sympy.Expr]] | None:
    """*e* as a polynomial over dummies for its sines and cosines (with their partners) and its
    other symbols, with the dummies and the square roots taken as generators; None when it is
    not such a polynomial.  Cached: an entry is differentiated in every searched variable."""
    dummies: dict[sympy.Expr, sympy.Dummy] = {}
    for atom in sorted(e.atoms(sympy.sin, sympy.cos), key=sympy.default_sort_key):
        u = atom.args[0]
        for f in (sympy.sin, sympy.cos):
            partner = f(u)
            if not isinstance(partner, (sympy.sin, sympy.cos)) or partner.args[0] != u:
                return None
            dummies.setdefault(partner, sympy.Dummy())
    rep = e.xreplace(dummies)
    gens = [*dummies.values(), *sorted(rep.free_symbols - set(dummies.values()), key=sympy.default_sort_key)]
    try:
        p, surds = poly(rep, gens)
    except sympy.PolynomialError:
        return None
    return p, tuple(dummies.items()), surds


def dag_diff(exprs: Sequence[sympy.Expr], x: sympy.Symbol) -> list[sympy.Expr]:
    """``de/dx`` of every expression, each shared subexpression differentiated once.

    The rules of sums, products, integer and rational powers, sines and cosines
    are applied node by node with a memo over the expressions' common
    subexpression graph (any other node goes to :func:`sympy.diff`); a node none
    of whose arguments depends on *x* gets 0 without a free-symbol query.  Exact,
    and equal to ``sympy.diff`` as a function (tested), not term by term.  On a
    12-stage chain's position columns (39,562 operations, 11 variables) it took a
    fraction of a second where ``sympy.diff`` took 4.7 s: the columns' graph has a
    few hundred distinct nodes, their expanded trees tens of thousands.
    """
    zero, one = sympy.Integer(0), sympy.Integer(1)
    memo: dict[sympy.Expr, sympy.Expr] = {}

    def d(e: sympy.Expr) -> sympy.Expr:
        hit = memo.get(e)
        if hit is not None:
            return hit
        if e.is_Symbol:
            r = one if e == x else zero
        elif e.is_Number or not e.args:
            r = zero
        elif e.is_Add:
            r = sympy.Add(*[d(a) for a in e.args])
        elif e.is_Mul:
            args = e.args
            terms = []
            for k, a in enumerate(args):
                da = d(a)
                if da != 0:
                    terms.append(sympy.Mul(*args[:k], da, *args[k + 1 :]))
            r = sympy.Add(*terms) if terms else zero
        elif e.is_Pow and e.exp.is_Rational:
            db = d(e.base)
            r = zero if db == 0 else e.exp * e.base ** (e.exp - 1) * db
        elif isinstance(e, (sympy.sin, sympy.cos)) and len(e.args) == 1:
            da = d(e.args[0])
            r = zero if da == 0 else (sympy.cos(e.args[0]) if isinstance(e, sympy.sin) else -sympy.sin(e.args[0])) * da
        else:
            r = sympy.diff(e, x)
        memo[e] = r
        return r

    return [d(e) for e in exprs]


def trig_diff(e: sympy.Expr, x: sympy.Symbol) -> sympy.Expr:
    """``de/dx`` of a polynomial in the joint variables and in sines and cosines of arguments
    linear in them, differentiated in a polynomial ring (the chain rule on the trig atoms:
    ``d sin(u) = cos(u) du``), which skips sympy's assumption queries; anything else goes to
    :func:`sympy.diff`.  Equal to ``sympy.diff(e, x)`` as a function (tested), not term by term.
    """
    if x not in e.free_symbols:
        return sympy.Integer(0)
    ring = _trig_ring(e)
    if ring is None:
        return sympy.diff(e, x)
    ring_poly, pairs, surds = ring
    dummies = dict(pairs)
    rates: dict[sympy.Expr, sympy.Expr] = {}
    for atom, _ in pairs:
        rate = sympy.diff(atom.args[0], x)
        if rate.free_symbols:
            return sympy.diff(e, x)
        rates[atom.args[0]] = rate
    gens = list(ring_poly.gens)
    out = ring_poly.diff(x) if x in gens else sympy.Poly(0, *gens, domain=ring_poly.domain)
    for atom, d in pairs:
        u = atom.args[0]
        if rates[u] == 0:
            continue
        inner = dummies[sympy.cos(u)] * rates[u] if isinstance(atom, sympy.sin) else -dummies[sympy.sin(u)] * rates[u]
        out += ring_poly.diff(d) * sympy.Poly(inner, *gens, domain=ring_poly.domain)
    back = {d: a for a, d in pairs}
    return out.as_expr().xreplace(back).xreplace(surds)
