"""Symbolic preparation of the worst-case search: the Gram matrix of the active columns.

For one index (``"r"``: J_w, ``"p"``: J_v) and the stages that move, the Gram
matrix ``M = J_x[:, A]^T J_x[:, A]`` of the active non-zero columns is formed
symbolically and put in a canonical form modulo ``sin^2 + cos^2 = 1``
(:func:`trig_canonical`), so identities cancel and only the joint variables
left in ``M`` are searched.  Symmetries ``sigma(v + pi) = sigma(v)`` and
``sigma(-v) = sigma(v)`` are proven on ``M`` and shrink the search box.  Large
column expressions go to the numeric path (``M`` formed in interval
arithmetic), more than :data:`MAX_ENUMERATED` columns to the first-order path.
The result is a :class:`Prep`, cached per kinematic form.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import sympy

from kinsens.analysis.worstcase import near
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG
from kinsens.core.interval import Interval, IntervalProgram, compile_intervals
from kinsens.model.chain import Chain
from kinsens.model.symbolic import OutOfTime, derive

__all__ = ["MAX_ENUMERATED", "trig_canonical"]

#: Largest number of active non-zero columns whose sign vectors the bound enumerates.
MAX_ENUMERATED = DEFAULT_CONFIG.max_enumerated

_SIMPLIFY_MAX_OPS = DEFAULT_CONFIG.simplify_max_ops
#: Above this many operations in the active columns the Gram matrix is not formed symbolically
#: (when their constants are rationals and square roots of integers; else the lower cap below).
_SYMBOLIC_GRAM_MAX_OPS = DEFAULT_CONFIG.symbolic_gram_max_ops
#: The cap for columns holding other radicals (``sin(pi/5)``'s nested ones), which leave sympy
#: in its generic domain, where the symbolic steps run some 40x slower.  (Sines and cosines of
#: other constants, ``sin(7/10)``, are generators of the polynomial ring like the joints'.)
_SYMBOLIC_GRAM_MAX_OPS_GENERIC = DEFAULT_CONFIG.symbolic_gram_max_ops_generic


def _gram_cap(exprs: Iterable[sympy.Expr]) -> int:
    """The size cap of the symbolic Gram matrix for columns *exprs* (see :data:`_SYMBOLIC_GRAM_MAX_OPS`)."""
    for e in exprs:
        for a in e.atoms(sympy.Pow):
            if not a.free_symbols and not (a.base.is_Integer and a.exp == sympy.S.Half):
                return _SYMBOLIC_GRAM_MAX_OPS_GENERIC
    return _SYMBOLIC_GRAM_MAX_OPS


@dataclass(frozen=True)
class _Prep:
    which: str
    cols: tuple[int, ...]
    column_dependencies: tuple[str, ...]
    searched: tuple[str, ...]
    searched_idx: tuple[int, ...]
    method: str
    pairs: tuple[tuple[int, int], ...] = ()
    box_program: IntervalProgram | None = None
    point_program: IntervalProgram | None = None
    parameters: tuple[str, ...] = ()
    #: per searched variable: (sigma(v + pi) == sigma(v), sigma(-v) == sigma(v)), proven symbolically
    symmetries: tuple[tuple[bool, bool], ...] = ()
    #: the active columns' entries (3 per column, exact, non-searched variables fixed), numeric paths only
    column_exprs: tuple[tuple[sympy.Expr, ...], ...] = ()
    #: second derivatives d2M/dq_j dq_l of the Gram entries, (j, l) in hess_pairs, block by block (gram path)
    hess_program: IntervalProgram | None = None
    hess_pairs: tuple[tuple[int, int], ...] = ()
    #: (chain index of a searched variable u, ((chain index of w, sign), ...)): u stands for
    #: ``u + sum sign_w w`` (sign +1: a sum of parallel axes turning alike, -1: a difference, axes
    #: turning opposite ways), the ws held at 0 in the Gram entries
    merged: tuple[tuple[int, tuple[tuple[int, int], ...]], ...] = ()
    #: per candidate column, the stage it belongs to (empty: column i is stage i's, the Jacobian's)
    column_stages: tuple[int, ...] = ()
    #: per candidate column, its name in results (empty: the stage names)
    labels: tuple[str, ...] = ()
    #: second derivatives of the active columns' entries (first-order path): per pair (j, l) of
    #: searched variables in column_hess_pairs, a block of 3 m entries, for the second-order bound
    column_hess_program: IntervalProgram | None = None
    column_hess_pairs: tuple[tuple[int, int], ...] = ()
    #: per searched variable: every active column is affine in it (proven symbolically), so the
    #: index is convex in it and its maximum over any interval lies at an end (:func:`_affine_in`)
    convex: tuple[bool, ...] = ()
    #: the multi-affine form of the polygon bound (:func:`_multiaffine_tensor`): "gram" (the Gram
    #: entries, one row per pair) or "columns" (the active columns' entries, 3 rows per column),
    #: empty when neither is multi-affine in the searched variables
    polygon_form: str = ""
    #: its coefficients, (rows, 3**k), and per searched variable whether it is an angle
    polygon_tensor: np.ndarray | None = field(default=None, compare=False, repr=False)
    polygon_angles: tuple[bool, ...] = ()
    #: near identities (:mod:`.near`): the kept columns' entries (3 per active column) in the
    #: variables near_vars, the bounds of each column's split-off entries, and per pair the slack
    #: that does not depend on the travels (dropped Gram monomials, twice, and merge residuals)
    near_program: IntervalProgram | None = field(default=None, compare=False, repr=False)
    near_vars: tuple[str, ...] = ()
    near_errors: tuple[tuple[float, float, float], ...] = ()
    near_pairs: tuple[float, ...] = ()

    def stage_of(self, column: int) -> int:
        """The stage candidate column *column* belongs to."""
        return self.column_stages[column] if self.column_stages else column


#: Largest integer multiple of a variable inside a sin/cos that is expanded by angle
#: formulas (``sin(300 t)`` would become a Chebyshev polynomial of degree 300).
MAX_TRIG_MULTIPLE = DEFAULT_CONFIG.max_trig_multiple
#: Most terms a sum inside a sin/cos may have to be expanded (``sin(a+b+...)`` has 2**(n-1) terms).
MAX_TRIG_SUM = DEFAULT_CONFIG.max_trig_sum
#: Most terms an entry may have once expanded for :func:`trig_canonical` to reduce it.
MAX_CANONICAL_TERMS = DEFAULT_CONFIG.max_canonical_terms
#: Most distinct angles of one entry for the reduction modulo ``sin^2 + cos^2 = 1``.
MAX_ANGLES = DEFAULT_CONFIG.max_angles


#: Largest operation count of the Gram matrix's second derivatives compiled for the Taylor bound.
MAX_HESSIAN_OPS = DEFAULT_CONFIG.max_hessian_ops
#: Largest number of open variables of a box for which the first-order path's second-order bound
#: (linearized columns at the 2**k corners) is formed.
MAX_VERTEX_DIMS = DEFAULT_CONFIG.max_vertex_dims
#: Most searched variables for the polygon bound ((2 + arcs)**k vertices per box and sign vector).
#: At 6, the 7-stage chain's sigma_p certifies after 1,192 boxes (15,640 without it).
MAX_POLYGON_VARS = DEFAULT_CONFIG.max_polygon_vars
#: Most harmonic terms formed while writing an index's entries in multi-affine form.
MAX_POLYGON_TERMS = DEFAULT_CONFIG.max_polygon_terms


class _TooLarge(Exception):
    """A symbolic step would exceed its size cap (the numeric path is used instead)."""


def _expandable(arg: sympy.Expr) -> bool:
    """Whether ``expand_trig`` of ``sin(arg)`` stays small: few terms, small integer multiples."""
    terms = sympy.Add.make_args(arg)
    if len(terms) > MAX_TRIG_SUM:
        return False
    for t in terms:
        c, _ = t.as_coeff_Mul()
        if c.is_Integer and abs(int(c)) > MAX_TRIG_MULTIPLE:
            return False
        if c.is_Rational and not c.is_Integer and (abs(c.p) > MAX_TRIG_MULTIPLE or c.q > MAX_TRIG_MULTIPLE):
            return False
    return True


def _count_exceeds(exprs: Iterable[sympy.Expr], factor: float, limit: float) -> bool:
    """Whether ``sum(count_ops(e)) * factor > limit``, counted until it does (count_ops is slow on
    long entries)."""
    total = 0
    for e in exprs:
        total += sympy.count_ops(e)
        if total * factor > limit:
            return True
    return False


def _expanded_terms(e: sympy.Basic, cap: int) -> int:
    """Upper bound of the number of terms of ``expand(e)``, capped at ``cap + 1`` (a walk of the DAG)."""
    memo: dict[sympy.Basic, int] = {}

    def terms(x: sympy.Basic) -> int:
        if x in memo:
            return memo[x]
        if x.is_Atom or isinstance(x, (sympy.sin, sympy.cos)):
            n = 1
        elif x.is_Add:
            n = 0
            for a in x.args:
                n += terms(a)
                if n > cap:
                    break
        elif x.is_Mul:
            n = 1
            for a in x.args:
                n *= terms(a)
                if n > cap:
                    break
        elif x.is_Pow and x.exp.is_Integer and x.exp > 0:
            b = terms(x.base)
            n = cap + 1 if b > 1 and int(x.exp) * math.log(b) > math.log(cap + 1) else b ** int(x.exp)
        else:
            n = 1
        n = min(n, cap + 1)
        memo[x] = n
        return n

    return terms(e)


def _canonical(e: sympy.Expr) -> sympy.Expr:
    """Canonical form of *e* modulo ``sin^2 + cos^2 = 1``, or :class:`_TooLarge` when a size cap is hit.

    Every step is bounded before it runs: angle formulas are applied only to
    sines and cosines of short sums with small multiples (others stay atoms,
    with their own relation), the number of terms of the expansion is
    estimated first, and the number of angles is capped.
    """
    atoms = e.atoms(sympy.sin, sympy.cos)
    small = {a: sympy.expand_trig(a) for a in atoms if _expandable(a.args[0])}
    for x in small.values():
        if _expanded_terms(x, MAX_CANONICAL_TERMS) > MAX_CANONICAL_TERMS:
            raise _TooLarge
    e = e.xreplace(small)
    if _expanded_terms(e, MAX_CANONICAL_TERMS) > MAX_CANONICAL_TERMS:
        raise _TooLarge
    angles = sorted({a.args[0] for a in e.atoms(sympy.sin, sympy.cos)}, key=sympy.default_sort_key)
    if not angles:
        return sympy.expand(e)
    if len(angles) > MAX_ANGLES:
        raise _TooLarge
    sines = [sympy.sin(a) for a in angles]
    cosines = [sympy.cos(a) for a in angles]
    try:
        # expanded in a polynomial ring over the trig atoms (much faster than sympy.expand)
        poly, surds = _poly(e, [*cosines, *sines])
    except sympy.PolynomialError:
        return sympy.expand(e)
    if any(c.has(*cosines, *sines) for c in poly.coeffs()):
        return sympy.expand(e)
    squares = {2 * len(angles) + k: int(surds[d].base) for k, d in enumerate(poly.gens[2 * len(angles):])}
    return _pythagorean_remainder(poly, len(angles), squares).as_expr().xreplace(surds)


def _pythagorean_remainder(poly: sympy.Poly, n: int, squares: Mapping[int, int] | None = None) -> sympy.Poly:
    """Remainder of *poly* (generators ``cos a_1 .. cos a_n, sin a_1 .. sin a_n``) modulo the
    ``cos^2 + sin^2 - 1``, lex order with cosines first: every ``cos^k`` with ``k >= 2`` is
    ``cos^(k mod 2) (1 - sin^2)^(k // 2)`` (binomially).  The relations have coprime leading
    terms, so they are a Groebner basis and this remainder, that of ``sympy.reduced``, is canonical.
    *squares* maps the index of a generator standing for ``sqrt(k)`` to ``k`` (``r**2 = k``).
    """
    squares = dict(squares or {})
    out: dict[tuple[int, ...], Any] = {}
    dom = poly.domain
    for mon, coeff in poly.rep.to_dict().items():  # native domain elements: no conversions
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
                    nxt.append((m2, c * dom.convert((-1) ** j * math.comb(k, j))))
            partial = nxt
        for m, c in partial:
            for g, k in squares.items():
                if m[g] >= 2:
                    c = c * dom.convert(k ** (m[g] // 2))
                    m[g] %= 2
            key = tuple(m)
            out[key] = out[key] + c if key in out else c
    kept = {m: c for m, c in out.items() if c}
    size = len(poly.gens)
    return sympy.Poly.new(type(poly.rep).from_dict(kept or {(0,) * size: dom.zero}, size - 1, dom), *poly.gens)


def trig_canonical(e: sympy.Expr) -> sympy.Expr:
    """Canonical form of a polynomial in sines and cosines.

    Expands (``expand_trig`` splits sums of angles) and reduces modulo
    ``cos(a)^2 + sin(a)^2 - 1`` for every angle ``a`` (lex order, cosines
    first: a Groebner basis, so the remainder is canonical and identities such
    as ``l^2 sin^2 + l^2 cos^2 = l^2`` cancel).  Tightens the interval bounds;
    the value is mathematically unchanged.  Bounded: an expression whose
    expansion would exceed the size caps (:data:`MAX_CANONICAL_TERMS`, angle
    formulas only for multiples up to :data:`MAX_TRIG_MULTIPLE` and sums of up
    to :data:`MAX_TRIG_SUM` terms) is returned unchanged.
    """
    if sympy.count_ops(e) > _SIMPLIFY_MAX_OPS:
        return e  # too large to expand cheaply; bounds stay valid, only less tight
    try:
        return _canonical(e)
    except _TooLarge:
        return e


def _exact_number(value: Any) -> sympy.Rational:
    """An exact rational of a parsed number (a float, a Fraction, a sympy number): its shortest decimal."""
    if isinstance(value, sympy.Rational):
        return value
    if isinstance(value, sympy.Float):
        return sympy.Rational(str(value))
    return sympy.Rational(str(value))


def _rationalized(e: sympy.Expr, subs: dict[sympy.Symbol, sympy.Expr]) -> sympy.Expr:
    """*e* with parameters replaced by exact values and every sympy Float by the rational of its decimal.

    Terms that cancel on paper then cancel exactly (``25 mm - 35 mm + 10 mm``
    is 0, not -1.7e-18), so a column on a rotation axis is recognised as zero.
    """
    e = e.xreplace(subs)
    floats = e.atoms(sympy.Float)
    if floats:
        e = e.xreplace({f: _exact_number(f) for f in floats})
    return e


def _is_zero(e: sympy.Expr) -> bool:
    if e == 0:
        return True
    if e.is_number:
        return bool(e.is_zero)
    if _expanded_terms(e, 200) <= 200:
        return sympy.expand(e) == 0
    return False


def _prepare(chain: Chain, which: str, moving: tuple[bool, ...], deadline: float = math.inf,
             stop: float = math.inf) -> _Prep:
    """Symbolic data of one index for the stages flagged *moving* (cached by kinematic form and values).

    The symbolic steps are capped by size; past *deadline* (``time.perf_counter``)
    the remaining symbolic work is skipped for the numeric path (not cached then).
    Past *stop* even that is given up: :class:`~kinsens.model.symbolic.OutOfTime`
    (the numeric path of a 16-stage chain takes seconds too).
    """
    key = (_structure_hash(chain), tuple(sorted((k, repr(v)) for k, v in chain.parameters.items())), which, moving)
    hit = _PREP_CACHE.get(key)
    if hit is not None:
        return hit
    prep, complete = _prepare_uncached(chain, which, moving, deadline, stop=stop)
    if complete:
        _PREP_CACHE[key] = prep
    return prep


_PREP_CACHE: dict[Any, _Prep] = {}


def _structure_hash(chain: Chain) -> Any:
    """Key of the kinematic form (:meth:`Chain.structure_key`), with the error columns' layout."""
    return (chain.structure_key(), tuple(st.error_slots for st in chain.stages))


def _rigid_stages(chain: Chain, low: int) -> list[int]:
    """The stages at or below *low* whose variable the columns of stage *low* and above do not depend on.

    A stage below *low* moves every frame those columns use rigidly, whatever
    its entries.  Stage *low* itself does too, unless its own column scales with
    its variable: a rate ``d motion/dq`` that holds the variable
    (``motion = sqrt(d_x)``) makes the column's length depend on it.
    """
    out = list(range(low))
    st = chain.stages[low]
    if st.symbol not in st.rate.free_symbols:
        out.append(low)
    return out


def _fixed_value(lo: float, hi: float) -> sympy.Rational:
    """An exact value inside ``[lo, hi]``: 0 if in range, else the rational of the midpoint's decimal."""
    if lo <= 0.0 <= hi:
        return sympy.Integer(0)
    return _exact_number(0.5 * (lo + hi))


def prepare_columns(
    key: Any,
    chain: Chain,
    which: str,
    all_columns: Sequence[sympy.Matrix],
    moving: tuple[bool, ...],
    column_stages: tuple[int, ...],
    labels: tuple[str, ...] = (),
    deadline: float = math.inf,
) -> _Prep:
    """Symbolic data of one index for any 3 x 1 columns with half-widths (cached under *key*).

    The engine's preparation for columns other than the Jacobian's (the error
    Jacobian's, six per stage): the same Gram path, caps and numeric fallback.

    Parameters
    ----------
    key : hashable
        Cache key: it must determine the columns and *moving* (e.g. the
        kinematic form, the index and the flags).
    chain : Chain
        The chain (variables, parameters, stage kinds).
    which : {"r", "p"}
        Recorded in the result.
    all_columns : sequence of sympy.Matrix (3 x 1)
        The candidate columns, in the chain's variable and parameter symbols.
    moving : tuple of bool
        Per column, whether it has a positive half-width.
    column_stages : tuple of int
        Per column, the stage it belongs to: a column moves rigidly with the
        stages at or below its own, which the search uses.
    labels : tuple of str
        Per column, its name in results.

    Returns
    -------
    _Prep
        ``cols`` index *all_columns*; the bounders take the half-widths of ``cols``.
    """
    full_key = (key, _structure_hash(chain), tuple(sorted((k, repr(v)) for k, v in chain.parameters.items())))
    hit = _PREP_CACHE.get(full_key)
    if hit is not None:
        return hit
    block = sympy.Matrix.hstack(*[sympy.Matrix(c) for c in all_columns])
    prep, complete = _prepare_uncached(chain, which, moving, deadline, block, tuple(column_stages), key, tuple(labels))
    if complete:
        _PREP_CACHE[full_key] = prep
    return prep


def _prepare_uncached(
    chain: Chain,
    which: str,
    moving: tuple[bool, ...],
    deadline: float,
    block: Any = None,
    column_stages: tuple[int, ...] = (),
    tag: Any = None,
    labels: tuple[str, ...] = (),
    stop: float = math.inf,
) -> tuple[_Prep, bool]:
    if block is None:
        # the unsimplified derivation is cheap (trigsimp is not); the Gram entries are canonicalized here
        model = derive(chain, simplify=False)
        model.require_closed("the certified worst case (it reads the closed-form Jacobian)")
        block = model.jacobian_w if which == "r" else model.jacobian_v
    ncols = block.shape[1]
    stage_of = (lambda i: column_stages[i]) if column_stages else (lambda i: i)
    subs = {sym: _exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}
    raw = [[_rationalized(block[r, i], subs) for r in range(3)] for i in range(ncols) if _going(stop)]
    cols = tuple(i for i in range(ncols) if _going(stop) and moving[i] and not all(_is_zero(e) for e in raw[i]))
    joint = {s.symbol: s.variable for s in chain.stages}
    syms = {v: s for s, v in joint.items()}
    col_free: set[sympy.Symbol] = set()
    for i in cols:
        for e in raw[i]:
            col_free |= e.free_symbols
    column_deps = tuple(v for s, v in ((s.symbol, s.variable) for s in chain.stages) if s in col_free)
    extra = {"column_stages": tuple(column_stages), "labels": tuple(labels)}
    if not cols:
        return _Prep(which, cols, column_deps, (), (), "zero", **extra), True
    # rigid-motion invariance: the variable of a stage at or below the lowest active column moves
    # every frame the active columns depend on (and the point) rigidly, about or along that stage's
    # own axis (its entries hold its variable only), so the Gram matrix does not depend on it
    low = min(stage_of(i) for i in cols)
    dropped = {chain.stages[i].symbol: _fixed_value(*chain.stages[i].range) for i in _rigid_stages(chain, low)}
    columns = [sympy.Matrix([e.xreplace(dropped) for e in raw[i]]) for i in cols]
    m = len(cols)
    entries = [e for c in columns for e in c]
    free: set[sympy.Symbol] = set()
    for e in entries:
        free |= e.free_symbols
    numeric_searched = tuple(v for s, v in ((s.symbol, s.variable) for s in chain.stages) if s in free)
    pairs = tuple((i, j) for i in range(m) for j in range(i, m))

    def numeric(method: str) -> _Prep:
        searched = numeric_searched
        idx = tuple(chain.variables.index(v) for v in searched)
        derivs = [g for v in searched if _going(stop) for g in _dag_diff(entries, syms[v])]
        _going(stop)
        box = compile_intervals(entries + derivs, searched)
        point = compile_intervals(entries, searched)
        convex = _convex_flags(entries, searched, syms, stop=stop)
        hess_program, hess_pairs = None, ()
        # the second-order bound of the first-order path: Hessians in the variables the boxes keep
        # open (the convex ones sit at the ends of their travels), for a few such variables
        open_dims = [j for j, c in enumerate(convex) if not c]
        if method == "first-order" and 0 < len(open_dims) <= MAX_VERTEX_DIMS and time.perf_counter() <= deadline:
            hp = tuple((j, l) for a, j in enumerate(open_dims) for l in open_dims[a:])
            n_e = len(entries)
            hess = [h for j, l in hp for h in _dag_diff(derivs[j * n_e : (j + 1) * n_e], syms[searched[l]])]
            if sum(sympy.count_ops(h) for h in hess) <= MAX_HESSIAN_OPS:
                hess_program, hess_pairs = compile_intervals(hess, searched), hp
        return _Prep(which, cols, column_deps, searched, idx, method, pairs if method == "gram-numeric" else (), box, point, (),
                     (), tuple(tuple(c) for c in columns), **extra, convex=convex,
                     column_hess_program=hess_program, column_hess_pairs=hess_pairs)

    if m > MAX_ENUMERATED:
        return numeric("first-order"), time.perf_counter() <= deadline
    if not near.has_long_rationals(entries) and sum(sympy.count_ops(e) for e in entries) > _gram_cap(entries):
        # (columns with decimal constants are measured by _structure_gram, in monomials once cleaned)
        # large expressions: the Gram matrix and its derivatives are formed in interval arithmetic
        # from the columns and their derivatives (no symbolic expansion, looser in flat directions)
        return numeric("gram-numeric"), time.perf_counter() <= deadline
    # the canonical Gram entries are formed once per kinematic form, parameters symbolic (cheap to
    # reuse across parameter sweeps), then the exact values are substituted
    struct = _structure_gram(chain, which, moving, block, deadline, column_stages, tag)
    if struct is None:
        return numeric("gram-numeric"), time.perf_counter() <= deadline
    sgram, ssym, smerge, snear = struct
    gram = []
    for a, b in pairs:
        g = sgram.get((cols[a], cols[b]))
        if g is None:
            return numeric("gram-numeric"), time.perf_counter() <= deadline
        g = g.xreplace(subs).xreplace(dropped)
        gram.append(sympy.expand(g) if _expanded_terms(g, MAX_CANONICAL_TERMS) <= MAX_CANONICAL_TERMS else g)
    gfree: set[sympy.Symbol] = set()
    for g in gram:
        gfree |= g.free_symbols
    searched = tuple(v for s, v in joint.items() if s in gfree)
    # variables the Gram matrix holds only as a sum (parallel axes: Puma's q2 + q3, UR5's q2 + q3 + q4)
    # or a difference (antiparallel axes: Jaco's q2 - q3 in sigma_r) are searched as one:
    # M(u, v) = f(u + s v) when dM/du = s dM/dv identically (s = +1 or -1), so v is set to 0 and
    # u spans the range of u + s v
    merged: dict[str, list[tuple[str, int]]] = {}
    if time.perf_counter() <= deadline:
        gram, searched, merged = smerge(gram, searched, deadline)
    idx = tuple(chain.variables.index(v) for v in searched)
    derivs = [_trig_diff(g, syms[v]) for v in searched for g in gram]
    # compiled in nested harmonic form where shorter (tighter enclosures; derivatives taken before)
    point = _compile_nested(gram, searched, chain, syms, deadline)
    box = _compile_nested(gram + derivs, searched, chain, syms, deadline) if searched else None
    symmetries = [ssym(v) if chain.stages[chain.variables.index(v)].joint == "revolute" else (False, False) for v in searched]
    # second derivatives for the second-order Taylor bound (capped by size)
    hess_program, hess_pairs = None, ()
    # (in one or two variables the mean-value form converges fast enough: no Hessians)
    k = len(searched)
    # a second derivative is about as large as a first one (the estimate runs 5-10 % high on the
    # suite's arms): skip Hessians estimated past the cap before forming them (they would be dropped)
    if k >= 3 and _count_exceeds(derivs, (k + 1) / 2, 1.1 * MAX_HESSIAN_OPS):
        k = 0
    if k >= 3 and time.perf_counter() <= deadline:
        hp = tuple((j, l) for j in range(k) for l in range(j, k))
        hess = [_trig_diff(derivs[j * len(gram) + p], syms[searched[l]]) for j, l in hp for p in range(len(gram))]
        if sum(sympy.count_ops(h) for h in hess) <= MAX_HESSIAN_OPS:
            hess_program, hess_pairs = _compile_nested(hess, searched, chain, syms, deadline), hp
    slack: dict[str, Any] = {}
    polygon_columns = entries
    if snear is not None:
        # what the near identities split off (:mod:`.near`): the kept columns (their enclosure over
        # the travels enters the slack) and the numbers that do not depend on the travels
        ng, residuals = snear
        kept = [[e.xreplace(subs).xreplace(dropped) for e in ng.columns[i]] for i in cols]
        polygon_columns = [e for c in kept for e in c]
        applied = [(u, w) for u, ws in merged.items() for w, _ in ws]
        per_pair = []
        for a, b in pairs:
            gk = (cols[a], cols[b])
            per_pair.append(2.0 * ng.dropped[gk] + sum(residuals[uw][gk] for uw in applied))
        kvars = sorted({str(x) for e in polygon_columns for x in e.free_symbols})
        slack = {"near_program": compile_intervals(polygon_columns, kvars), "near_vars": tuple(kvars),
                 "near_errors": tuple(ng.column_errors[i] for i in cols),
                 # (a sum of a few non-negative doubles: rounded up by a relative 1e-15, some 4 ulps)
                 "near_pairs": tuple(float(np.nextafter(x * (1 + 1e-15), np.inf)) if x else 0.0 for x in per_pair)}
    polygon = _polygon_form(gram, polygon_columns, searched, merged, chain, syms, deadline)
    prep = _Prep(which, cols, column_deps, searched, idx, "gram" if searched else "constant", pairs, box, point, (),
                 tuple(symmetries), (), hess_program, hess_pairs,
                 tuple((chain.variables.index(v), tuple((chain.variables.index(w), sg) for w, sg in ws)) for v, ws in merged.items()),
                 **extra, convex=_convex_flags(entries, searched, syms, merged), **polygon, **slack)
    # (a step past the deadline was skipped or cut short: such a preparation is not cached, so a
    # later call with more time gets the whole one, whatever the earlier calls' clocks did)
    return prep, time.perf_counter() <= deadline


def near_slack(prep: _Prep, chain: Chain, box: np.ndarray) -> np.ndarray | None:
    """Per pair of *prep*, a proven bound of ``|M_ij - f_ij|`` over the travels *box* (n, 2): the
    exact Gram entry against the searched one (:mod:`.near`); None when nothing was split off.

    ``M_ij = a_i.a_j + a_i.r_j + r_i.a_j + r_i.r_j`` with ``|r_i[k]| <= e_ik`` and
    ``|a_i[k]| <= A_ik`` (the kept entries enclosed over the box), so the column part is at
    most ``sum_k A_ik e_jk + e_ik A_jk + e_ik e_jk``; the Gram entries' dropped monomials and
    the merge residuals are bounded by numbers (``near_pairs``).
    """
    if prep.near_program is None:
        return None
    m = len(prep.cols)
    X = [Interval(np.array([box[chain.variables.index(v), 0]]), np.array([box[chain.variables.index(v), 1]]))
         for v in prep.near_vars]
    with np.errstate(all="ignore"):
        out = prep.near_program(*X, shape=(1,))
    A = np.array([max(abs(float(o.lo[0])), abs(float(o.hi[0]))) for o in out]).reshape(m, 3)
    A = np.where(np.isnan(A), np.inf, A)
    e = np.array(prep.near_errors, dtype=float).reshape(m, 3)
    res = np.empty(len(prep.pairs))
    for p, (a, b) in enumerate(prep.pairs):
        col = float((A[a] * e[b] + e[a] * A[b] + e[a] * e[b]).sum())
        # (nine products and sums of non-negative doubles, and one more sum: within 12 ulps)
        res[p] = float(np.nextafter((col + prep.near_pairs[p]) * (1 + 16 * 2.0**-53), np.inf)) if col or prep.near_pairs[p] else 0.0
    return res


@lru_cache(maxsize=None)
def _harmonics(a: int, b: int) -> tuple[tuple[int, sympy.Rational, sympy.Rational], ...]:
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


def _nested_terms(terms: dict[tuple[int, ...], sympy.Expr], trig: list[sympy.Symbol], poly: list[sympy.Symbol]) -> sympy.Expr:
    """The polynomial *terms* (exponents of cos, sin of each *trig* variable, then of each *poly*
    one -> coefficient) nested: harmonics of the first trig variable times nested rest, and
    Horner's scheme in the polynomial variables."""
    if not terms:
        return sympy.Integer(0)
    if trig:
        x = trig[0]
        groups: dict[tuple[int, int], dict[tuple[int, ...], sympy.Expr]] = {}
        for mon, coeff in terms.items():
            for h, c, sn in _harmonics(mon[0], mon[1]):
                for kind, k in ((0, c), (1, sn)):
                    if k != 0 and not (h == 0 and kind == 1):
                        g = groups.setdefault((h, kind), {})
                        g[mon[2:]] = g.get(mon[2:], sympy.Integer(0)) + k * coeff
        out = []
        for (h, kind), inner in sorted(groups.items()):
            inner = {m: v for m, v in inner.items() if v != 0}
            if inner:
                atom = sympy.Integer(1) if h == 0 else (sympy.cos if kind == 0 else sympy.sin)(h * x)
                out.append(atom * _nested_terms(inner, trig[1:], poly))
        return sympy.Add(*out)
    if poly:
        d = poly[0]
        by_power: dict[int, dict[tuple[int, ...], sympy.Expr]] = {}
        for mon, coeff in terms.items():
            g = by_power.setdefault(mon[0], {})
            g[mon[1:]] = g.get(mon[1:], sympy.Integer(0)) + coeff
        res: sympy.Expr = sympy.Integer(0)
        for power in range(max(by_power), -1, -1):
            res = res * d + _nested_terms({m: v for m, v in by_power.get(power, {}).items() if v != 0}, [], poly[1:])
        return res
    return sympy.Add(*terms.values())


def _nested(e: sympy.Expr, trig: Sequence[sympy.Symbol], poly: Sequence[sympy.Symbol]) -> sympy.Expr:
    """*e* (a polynomial in the sines and cosines of *trig* and in *poly*) in nested harmonic form
    (*e* itself when it is not such a polynomial).

    ``cos(x)**a sin(x)**b`` products become sums of ``cos(h x)``, ``sin(h x)``
    (exact product-to-sum identities), each harmonic of the first variable
    multiplies the nested form of its coefficient, and linear variables go by
    Horner's scheme.  Every variable then occurs in few places, so interval
    enclosures are tighter (about 2x for the position Gram matrices of
    revolute arms); the value is the same.
    """
    gens = [f(x) for x in trig for f in (sympy.cos, sympy.sin)] + list(poly)
    if not gens or not e.free_symbols:
        return e
    try:
        P, surds = _poly(e, gens)
    except sympy.PolynomialError:
        return e
    if any(not g.is_number for g in P.coeffs()):
        return e  # other functions of the variables in the coefficients: left as they are
    return _nested_terms(dict(P.terms()), list(trig), [*poly, *surds]).xreplace(surds)


def _compile_nested(exprs: Sequence[sympy.Expr], searched: Sequence[str], chain: Chain,
                    syms: Mapping[str, sympy.Symbol], deadline: float) -> IntervalProgram:
    """The interval program of *exprs* in nested harmonic form (:func:`_nested`) or as they are,
    whichever is shorter (nesting pays where entries are long products, as in the position
    Gram matrices of arms; short multilinear entries gain nothing).  Past *deadline* (the
    preparation's share of the time cap) the expressions are compiled as they are."""
    trig = [syms[v] for v in searched if chain.stages[chain.variables.index(v)].joint == "revolute"]
    poly = [syms[v] for v in searched if chain.stages[chain.variables.index(v)].joint != "revolute"]
    plain = compile_intervals(exprs, searched)
    forms = []
    for e in exprs:
        if time.perf_counter() > deadline:
            return plain
        forms.append(_nested(e, trig, poly))
    nested = compile_intervals(forms, searched)
    return nested if len(nested._ops) < len(plain._ops) else plain


def _poly(e: sympy.Expr, gens: Sequence[sympy.Expr]) -> tuple[sympy.Poly, dict[sympy.Dummy, sympy.Expr]]:
    """``sympy.Poly(e, *gens)`` and the square roots of integers it took as generators.

    A coefficient holding ``sqrt(3)`` (60-degree twists) puts sympy in its generic
    ``EX`` domain, where products run some 40x slower (and an algebraic field
    converts each coefficient slower still): such square roots become extra
    generators (dummies appended to *gens*, returned with their values), so the
    domain stays rational.  Reduce ``r**2`` to its integer where a canonical
    form is needed (:func:`_pythagorean_remainder`).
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
        poly, surds = _poly(rep, gens)
    except sympy.PolynomialError:
        return None
    return poly, tuple(dummies.items()), surds


def _dag_diff(exprs: Sequence[sympy.Expr], x: sympy.Symbol) -> list[sympy.Expr]:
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


def _trig_diff(e: sympy.Expr, x: sympy.Symbol) -> sympy.Expr:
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
    poly, pairs, surds = ring
    dummies = dict(pairs)
    rates: dict[sympy.Expr, sympy.Expr] = {}
    for atom, _ in pairs:
        rate = sympy.diff(atom.args[0], x)
        if rate.free_symbols:
            return sympy.diff(e, x)
        rates[atom.args[0]] = rate
    gens = list(poly.gens)
    out = poly.diff(x) if x in gens else sympy.Poly(0, *gens, domain=poly.domain)
    for atom, d in pairs:
        u = atom.args[0]
        if rates[u] == 0:
            continue
        inner = dummies[sympy.cos(u)] * rates[u] if isinstance(atom, sympy.sin) else -dummies[sympy.sin(u)] * rates[u]
        out += poly.diff(d) * sympy.Poly(inner, *gens, domain=poly.domain)
    back = {d: a for a, d in pairs}
    return out.as_expr().xreplace(back).xreplace(surds)


#: Largest size (operations) of the column entries the affinity test differentiates.
MAX_AFFINE_OPS = DEFAULT_CONFIG.max_affine_ops


def _affine_in(entries: Sequence[sympy.Expr], x: sympy.Symbol) -> bool:
    """Whether every entry is affine in *x*: its second derivative is identically zero.

    Proven structurally (``diff`` returns 0 only when it is); an entry whose
    second derivative does not come out as 0 counts as not affine (a missed
    reduction, never a wrong one), and so, without differentiating, does an
    entry holding *x* inside a sine or cosine (a revolute stage's variable:
    differentiating a 12-stage chain's columns twice took seconds).
    """
    for e in entries:
        if x not in e.free_symbols:
            continue
        if any(x in f.free_symbols for f in e.atoms(sympy.sin, sympy.cos)) or sympy.diff(e, x, 2) != 0:
            return False
    return True


def _going(stop: float) -> bool:
    """True, or :class:`~kinsens.model.symbolic.OutOfTime` past *stop* (``time.perf_counter``)."""
    if time.perf_counter() > stop:
        raise OutOfTime
    return True


def _convex_flags(entries: Sequence[sympy.Expr], searched: Sequence[str], syms: dict[str, sympy.Symbol],
                  merged: Mapping[str, Any] | None = None, stop: float = math.inf) -> tuple[bool, ...]:
    """Per searched variable, whether the index is convex in it.

    With every active column affine in a variable ``x`` (others fixed), each
    ``||sum_k s_k h_k c_k(q)||`` is the norm of an affine function of ``x``,
    convex, and so is their maximum over the sign vectors ``s``: the index's
    maximum over an interval of ``x`` lies at one of its ends.  Linear stages
    give such variables (positions are affine in them, orientations do not
    depend on them).  A variable standing for a sum or difference is never flagged.
    """
    if sum(sympy.count_ops(e) for e in entries if _going(stop)) > MAX_AFFINE_OPS:
        return tuple(False for _ in searched)
    merged = merged or {}
    return tuple(_going(stop) and v not in merged and _affine_in(entries, syms[v]) for v in searched)


def _surely_nonzero(e: sympy.Expr) -> bool:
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


def _sum_sign(entries: list[sympy.Expr], u: sympy.Symbol, v: sympy.Symbol) -> int:
    """+1 if every entry depends on *u* and *v* only through ``u + v`` (equal partial derivatives),
    -1 if only through ``u - v`` (opposite ones), else 0; proven by canonical forms (a size cap
    proves nothing)."""
    for sign in (1, -1):
        for g in entries:
            d = _trig_diff(g, u) - sign * _trig_diff(g, v)
            if d == 0:
                continue
            if _surely_nonzero(d):
                break
            c = _canonical_or_none(d)
            if c is None or c != 0:
                break
        else:
            return sign
    return 0


def _merge_sums(gram: list[sympy.Expr], searched: tuple[str, ...], syms: dict[str, sympy.Symbol], chain: Chain,
                holds: Any) -> tuple[list[sympy.Expr], tuple[str, ...], dict[str, list[tuple[str, int]]]]:
    """Merge revolute variables the Gram entries hold only through their sum or difference
    (``holds(u, v)`` proves it: +1, -1 or 0); *u* then stands for ``u + sign v`` and *v* is set to 0."""
    merged: dict[str, list[tuple[str, int]]] = {}
    rev = [v for v in searched if chain.stages[chain.variables.index(v)].joint == "revolute"]
    gone: set[str] = set()
    for a, u in enumerate(rev):
        if u in gone:
            continue
        for v in rev[a + 1 :]:
            if v in gone:
                continue
            sign = holds(u, v)
            if sign:
                gram = [g.xreplace({syms[v]: sympy.Integer(0)}) for g in gram]
                merged.setdefault(u, []).append((v, sign))
                gone.add(v)
    return gram, tuple(v for v in searched if v not in gone), merged


_GRAM_CACHE: dict[Any, Any] = {}


def _structure_gram(
    chain: Chain, which: str, moving: tuple[bool, ...], block: Any, deadline: float,
    column_stages: tuple[int, ...] = (), tag: Any = None,
) -> Any:
    """Canonical Gram entries of the columns non-zero for symbolic parameters, by global column pair,
    and a function proving the symmetries of a variable; None when a size cap is hit.

    Cached by kinematic form: a parameter sweep canonicalizes once.  Symmetries
    proven for the symbolic parameters hold for every value and for every subset
    of the columns (a principal submatrix of ``D M D``).
    """
    key = (_structure_hash(chain), which, moving, tag)
    if key in _GRAM_CACHE:
        return _GRAM_CACHE[key]
    ncols = block.shape[1]
    raw = [[_rationalized(block[r, i], {}) for r in range(3)] for i in range(ncols)]
    scols = tuple(i for i in range(ncols) if moving[i] and not all(_is_zero(e) for e in raw[i]))
    low = min(column_stages[i] if column_stages else i for i in scols)
    dropped = {chain.stages[i].symbol: _fixed_value(*chain.stages[i].range) for i in _rigid_stages(chain, low)}
    columns = {i: sympy.Matrix([e.xreplace(dropped) for e in raw[i]]) for i in scols}
    flat = [e for c in columns.values() for e in c]
    # constants held as 40-digit decimals (URDF angles, oblique rotations): the near identities'
    # path, where residues of 1e-40 (orthogonality) or of the file's digits (nearly parallel axes)
    # are split off with their bounds (:mod:`.near`); exact constants keep the path below
    ng = None
    if len(scols) <= MAX_ENUMERATED and near.has_long_rationals(flat):
        ng = near.near_gram({i: tuple(columns[i]) for i in scols}, _expandable, _expanded_terms, deadline=deadline)
        if ng is None and time.perf_counter() > deadline:
            return None  # (not cached: a later call with more time gets the whole preparation)
        if ng is not None and not ng.changed:
            ng = None
    if ng is not None:
        if ng.column_terms > _gram_cap(flat):
            _GRAM_CACHE[key] = None  # (the cap in monomials of the kept columns)
            return None
        gram: dict[tuple[int, int], sympy.Expr | None] = dict(ng.gram)
    else:
        if (len(scols) > MAX_ENUMERATED
                or sum(sympy.count_ops(e) for e in flat) > _gram_cap(flat)):
            _GRAM_CACHE[key] = None  # a size cap: the numeric path, every time
            return None
        gram = {}
        for a in range(len(scols)):
            for b in range(a, len(scols)):
                if time.perf_counter() > deadline:
                    return None
                i, j = scols[a], scols[b]
                g = (columns[i].T * columns[j])[0, 0]
                try:
                    gram[(i, j)] = None if sympy.count_ops(g) > _SIMPLIFY_MAX_OPS else _canonical(g)
                except _TooLarge:
                    gram[(i, j)] = None
    pairs = tuple((a, b) for a in range(len(scols)) for b in range(a, len(scols)))
    entries = [gram[(scols[a], scols[b])] for a, b in pairs]
    memo: dict[str, tuple[bool, bool]] = {}
    syms = {s.variable: s.symbol for s in chain.stages}

    def symmetry(v: str) -> tuple[bool, bool]:
        if v not in memo:
            if any(e is None for e in entries):
                memo[v] = (False, False)
            else:
                x = syms[v]
                ents = [e for e in entries if e is not None]
                memo[v] = (_gram_symmetry(ents, pairs, len(scols), x, x + sympy.pi), _gram_symmetry(ents, pairs, len(scols), x, -x))
        return memo[v]

    sums: dict[tuple[str, str], int] = {}

    def merge(vgram: list[sympy.Expr], searched: tuple[str, ...], dl: float) -> tuple[list[sympy.Expr], tuple[str, ...], dict[str, list[tuple[str, int]]]]:
        # which pairs the structure's Gram entries hold only as a sum is proven once (parameters
        # symbolic: it then holds for every value and every subset of the columns)
        ents = [e for e in entries if e is not None]
        if len(ents) < len(entries):
            return vgram, searched, {}

        def holds(u: str, v: str) -> int:
            if (u, v) not in sums:
                if time.perf_counter() > dl:
                    return 0
                if ng is None:
                    sums[(u, v)] = _sum_sign(ents, syms[u], syms[v])
                else:
                    # nearly a sum or a difference: merged with the residual's bound (exact ones: 0)
                    sums[(u, v)] = 0
                    for sign in (1, -1):
                        res = near.merge_residual(ng, syms[u], syms[v], sign)
                        if res is not None:
                            sums[(u, v)] = sign
                            residuals[(u, v)] = res
                            break
            return sums[(u, v)]

        return _merge_sums(vgram, searched, syms, chain, holds)

    #: (u, v) -> per global column pair, the bound of the merge's residual (near path)
    residuals: dict[tuple[str, str], dict[tuple[int, int], float]] = {}
    out = (gram, symmetry, merge, (ng, residuals) if ng is not None else None)
    _GRAM_CACHE[key] = out
    return out


def _polygon_form(gram: Sequence[sympy.Expr], entries: Sequence[sympy.Expr], searched: tuple[str, ...],
                  merged: Mapping[str, Sequence[tuple[str, int]]], chain: Chain, syms: Mapping[str, sympy.Symbol],
                  deadline: float) -> dict[str, Any]:
    """The polygon bound's data (:class:`_Prep` fields): the Gram entries if they are multi-affine
    (sigma_r of D-H chains), else the columns' entries (sigma_p), else nothing.

    The columns are taken at the Gram matrix's configurations: the variables a
    merged one stands for at 0, the variables the Gram matrix does not hold at
    an exact value of their travel (any value gives the same Gram matrix).
    """
    k = len(searched)
    if not 0 < k <= MAX_POLYGON_VARS or time.perf_counter() > deadline:
        return {}
    angles = tuple(chain.stages[chain.variables.index(v)].joint == "revolute" for v in searched)
    tensor = _multiaffine_tensor(gram, searched, angles, syms, deadline)
    if tensor is not None:
        return {"polygon_form": "gram", "polygon_tensor": tensor, "polygon_angles": angles}
    held = {syms[w]: sympy.Integer(0) for ws in merged.values() for w, _ in ws}
    keep = {syms[v] for v in searched}
    for st in chain.stages:
        if st.symbol not in keep and st.symbol not in held:
            held[st.symbol] = _fixed_value(*st.range)
    tensor = _multiaffine_tensor([e.xreplace(held) for e in entries], searched, angles, syms, deadline)
    if tensor is not None:
        return {"polygon_form": "columns", "polygon_tensor": tensor, "polygon_angles": angles}
    return {}


def _multiaffine_tensor(exprs: Sequence[sympy.Expr], searched: Sequence[str], angles: Sequence[bool],
                        syms: Mapping[str, sympy.Symbol], deadline: float) -> np.ndarray | None:
    """*exprs* as multi-affine functions of the searched variables' harmonics, or None.

    An entry of a D-H chain's columns is a product of transforms each holding
    one joint's variable, so on the torus it is affine in ``(cos q, sin q)`` of
    every angle ``q`` (and in every displacement) separately; the Gram entries
    of sigma_r, ``z_i . z_j``, are too.  Each entry is written exactly as
    ``sum_b T_b prod_j phi_j[b_j]`` with ``phi_j = (1, cos q_j, sin q_j)`` for an
    angle and ``(1, d_j, 0)`` for a displacement (product-to-sum identities per
    monomial, :func:`_harmonics`); an entry with a non-vanishing second harmonic,
    a square of a displacement or another function of a variable gives None.

    Returns
    -------
    ndarray, shape (len(exprs), 3**k)
        The coefficients ``T``, variable 0 the slowest index (floats of the
        exact sums, within an ulp).
    """
    k = len(searched)
    gens: list[sympy.Expr] = []
    for v, ang in zip(searched, angles):
        x = syms[v]
        gens += [sympy.cos(x), sympy.sin(x)] if ang else [x]
    out = np.zeros((len(exprs), 3**k))
    budget = MAX_POLYGON_TERMS
    mine = {syms[v] for v in searched}
    for row, e in enumerate(exprs):
        if time.perf_counter() > deadline:
            return None
        # sines and cosines of sums (a joint's offset, angles added) by the addition formulas; a
        # multiple of a variable (a geared stage: cos(300 q)) is a higher harmonic: no polygon form
        atoms = [a for a in e.atoms(sympy.sin, sympy.cos) if a.args[0].free_symbols & mine]
        for a in atoms:
            arg = a.args[0]
            if len(sympy.Add.make_args(arg)) > MAX_TRIG_SUM or not arg.is_polynomial(*mine):
                return None
            if any(abs(arg.coeff(x)) != 1 for x in arg.free_symbols & mine):
                return None
        e = e.xreplace({a: sympy.expand_trig(a) for a in atoms})
        try:
            P, surds = _poly(sympy.expand(e), gens)
        except sympy.PolynomialError:
            return None
        sv = list(surds.values())
        acc: dict[tuple[Any, ...], sympy.Expr] = {}
        for mon, coeff in P.terms():
            c = sympy.Mul(coeff, *[a**n for a, n in zip(sv, mon[len(gens):])])
            if not c.is_number:
                return None
            factors: list[list[tuple[Any, sympy.Expr]]] = []
            pos = 0
            for ang in angles:
                if ang:
                    a, b = mon[pos], mon[pos + 1]
                    pos += 2
                    f: list[tuple[Any, sympy.Expr]] = []
                    for h, ch, sh in _harmonics(a, b):
                        if h == 0:
                            f.append((0, ch))
                        elif h == 1:
                            f += [(1, ch), (2, sh)]
                        else:
                            f += [(("h", h, 0), ch), (("h", h, 1), sh)]
                    factors.append([t for t in f if t[1] != 0])
                else:
                    a = mon[pos]
                    pos += 1
                    factors.append([(a if a <= 1 else ("h", a, 0), sympy.Integer(1))])
            n_terms = 1
            for f in factors:
                n_terms *= len(f)
            budget -= n_terms
            if budget < 0:
                return None
            for combo in itertools.product(*factors):
                key = tuple(t[0] for t in combo)
                acc[key] = acc.get(key, sympy.Integer(0)) + sympy.Mul(c, *[t[1] for t in combo])
        for key, val in acc.items():
            val = sympy.expand(val)
            if any(not isinstance(b, int) for b in key):
                if val != 0:
                    return None  # a second harmonic (or a square) that does not cancel
                continue
            idx = 0
            for b in key:
                idx = 3 * idx + b
            out[row, idx] = float(val)
    return out


@lru_cache(maxsize=4096)
def _column_reach(chain: Chain, which: str, i: int) -> float:
    """A proven upper bound of ``max |J_i|`` over the travels from the link lengths (inf when it does not apply).

    For a revolute stage ``|J_w,i| = |dm/dq|`` (``m`` its motion) and
    ``|J_v,i| <= |dm/dq| |p - o|`` with ``o`` the origin of its frame, on its
    axis, and ``|p - o|`` bounded by :func:`_reach_from` of the stage above.
    For a prismatic stage ``|J_v,i| = |dm/dq|`` and ``J_w,i = 0``.
    """
    subs = {sym: _exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}
    st = chain.stages[i]
    try:
        rate = _max_abs_over_travel(st.rate, st, subs)
        if st.joint == "revolute":
            if which == "r":
                return rate
            return float(np.nextafter(rate * _reach_from(chain, i + 1) * (1 + 1e-12), np.inf))
        return 0.0 if which == "r" else rate
    except (ValueError, TypeError, ZeroDivisionError, OverflowError):
        return math.inf


def _max_abs_over_travel(expr: Any, stage: Any, subs: dict[sympy.Symbol, sympy.Expr]) -> float:
    """A proven bound of ``|expr|`` over *stage*'s travel (its variable only; parameters in *subs*), or inf."""
    e = _rationalized(sympy.sympify(expr), subs)
    if e.free_symbols - {stage.symbol}:
        return math.inf
    prog = compile_intervals([e], (stage.variable,))
    lo, hi = stage.range
    (out,) = prog(Interval(np.array([lo]), np.array([hi])), shape=(1,))
    v = float(max(abs(out.lo[0]), abs(out.hi[0])))
    return v if math.isfinite(v) else math.inf


def _reach_from(chain: Chain, i: int) -> float:
    """A proven upper bound of the distance from the origin of stage ``i - 1``'s frame (the base
    frame for ``i = 0``) to the tool point over the travels (inf when a term is unbounded).

    Each stage ``j >= i`` moves the point by its placement's translation ``t_j``
    and, if prismatic, by its motion along a unit axis (rotations keep lengths):
    ``sum_{j >= i} (|t_j| + max |m_j|) + |t|``, ``t`` the origin of the ``[tool]`` transform.
    """
    try:
        reach = 0.0
        for j in range(i, chain.n + 1):
            for term in _reach_terms(chain, j):
                reach += term
        if not math.isfinite(reach):
            return math.inf
        return float(np.nextafter(reach * (1 + 1e-12), np.inf))
    except (ValueError, TypeError, ZeroDivisionError, OverflowError):
        return math.inf


@lru_cache(maxsize=4096)
def _reach_terms(chain: Chain, j: int) -> tuple[float, ...]:
    """The terms of stage *j* in :func:`_reach_from`, in order (``j = n``: the tool's); cached, since
    every column's reach sums those above it (a 64-stage chain: 2,000 sympy evaluations otherwise)."""
    subs = {sym: _exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}

    def length(column: Any) -> float:
        entries = [_rationalized(sympy.sympify(e), subs) for e in column]
        if any(e.free_symbols for e in entries):
            return math.inf
        return float(np.nextafter(math.sqrt(sum(float(e) ** 2 for e in entries)) * (1 + 1e-15), np.inf))

    if j == chain.n:
        return (length(sympy.Matrix(chain.tool_transform)[:3, 3]),)
    sj = chain.stages[j]
    terms = [length(sympy.Matrix(sj.placement)[:3, 3])]
    if sj.joint == "prismatic":
        terms.append(_max_abs_over_travel(sj.motion, sj, subs))
    return tuple(terms)


_COLUMN_CACHE: dict[Any, _Prep] = {}


def _column_norm_prep(prep: _Prep, chain: Chain, c: int) -> _Prep:
    """Numeric preparation of ``|J_i|^2`` for the active column number *c* of *prep* (one-column Gram matrix).

    The norm of column i is invariant under the motion of stages 0..i (rigid
    motions of everything it depends on), so those variables are fixed and
    only the stages above are searched.
    """
    key = (id(prep), c)
    hit = _COLUMN_CACHE.get(key)
    if hit is not None and hit.cols == (prep.cols[c],):
        return hit
    i = prep.cols[c]
    fixed = {chain.stages[j].symbol: _fixed_value(*chain.stages[j].range) for j in _rigid_stages(chain, prep.stage_of(i))}
    entries = [e.xreplace(fixed) for e in prep.column_exprs[c]]
    free: set[sympy.Symbol] = set()
    for e in entries:
        free |= e.free_symbols
    searched = tuple(s.variable for s in chain.stages if s.symbol in free)
    idx = tuple(chain.variables.index(v) for v in searched)
    syms = {s.variable: s.symbol for s in chain.stages}
    derivs = [g for v in searched for g in _dag_diff(entries, syms[v])]
    box = compile_intervals(entries + derivs, searched)
    point = compile_intervals(entries, searched)
    out = _Prep(prep.which, (i,), prep.column_dependencies, searched, idx, "gram-numeric", ((0, 0),), box, point, (),
                convex=_convex_flags(entries, searched, syms))
    _COLUMN_CACHE[key] = out
    return out


def _canonical_or_none(e: sympy.Expr) -> sympy.Expr | None:
    """:func:`_canonical` of *e*, or None when a size cap is hit (the symmetry is then not claimed)."""
    try:
        return _canonical(e)
    except _TooLarge:
        return None


def _gram_symmetry(
    gram: list[sympy.Expr], pairs: tuple[tuple[int, int], ...], m: int, v: sympy.Symbol, image: sympy.Expr
) -> bool:
    """Whether ``M(v -> image) = D M D`` for a diagonal sign matrix D, proven symbolically.

    Then ``sigma`` takes the same value at ``v`` and at ``image``: flipping the sign of
    a column does not change the maximum over the sign vectors.  The signs of the
    non-zero off-diagonal entries must be consistent with some D (a two-colouring
    of the columns); the diagonal must be unchanged.
    """
    parity: dict[tuple[int, int], int] = {}
    for (i, j), g in zip(pairs, gram):
        if g == 0:
            continue
        moved = g.xreplace({v: image})
        if not _surely_nonzero(moved - g) and _canonical_or_none(moved - g) == 0:
            parity[(i, j)] = 1
        elif i != j and not _surely_nonzero(moved + g) and _canonical_or_none(moved + g) == 0:
            parity[(i, j)] = -1
        else:
            return False
    signs: dict[int, int] = {}
    neighbours: dict[int, list[tuple[int, int]]] = {i: [] for i in range(m)}
    for (i, j), p in parity.items():
        if i != j:
            neighbours[i].append((j, p))
            neighbours[j].append((i, p))
    for start in range(m):
        if start in signs:
            continue
        signs[start] = 1
        stack = [start]
        while stack:
            i = stack.pop()
            for j, p in neighbours[i]:
                want = signs[i] * p
                if j not in signs:
                    signs[j] = want
                    stack.append(j)
                elif signs[j] != want:
                    return False
    return True


def _reduce_range(lo: float, hi: float, shift_pi: bool, even: bool) -> tuple[float, float]:
    """A sub-range of ``[lo, hi]`` over which sigma takes every value it takes on ``[lo, hi]``.

    With ``sigma(v + pi) = sigma(v)`` every real v has an equivalent in any range
    of length pi; with ``sigma(-v) = sigma(v)`` too, in ``[0, pi/2]``; with
    evenness alone, ``v`` and ``-v`` are equivalent.  A reduced range is used
    only when it lies inside the travel, so the returned maximizer is in range.
    """
    half = 0.5 * math.pi
    if shift_pi and even and lo <= 0.0 and hi >= half:
        return 0.0, half
    if shift_pi and hi - lo >= math.pi:
        return lo, lo + math.pi
    if even and lo <= 0.0 <= hi:
        return (0.0, hi) if hi >= -lo else (lo, 0.0)
    return lo, hi


