"""Symbolic preparation of the worst-case search: the Gram matrix of the active columns.

For one index (``"r"``: J_w, ``"p"``: J_v) and the stages that move, the Gram
matrix ``M = J_x[:, A]^T J_x[:, A]`` of the active non-zero columns is formed
symbolically and put in a canonical form modulo ``sin^2 + cos^2 = 1``
(:func:`~kinsens.analysis.worstcase.trig.trig_canonical`), so identities cancel and only the joint variables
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
from kinsens.analysis.worstcase.derivatives import dag_diff, trig_diff
from kinsens.analysis.worstcase.exact import exact_number, fixed_value, rationalized
from kinsens.analysis.worstcase.trig import (
    TooLarge,
    canonical,
    canonical_or_none,
    compile_nested,
    count_exceeds,
    expandable,
    expanded_terms,
    harmonics,
    is_zero,
    poly,
    surely_nonzero,
    trig_canonical,
)
from kinsens.core.interval import Interval, IntervalProgram, compile_intervals
from kinsens.model.chain import Chain
from kinsens.model.symbolic import OutOfTime, derive

__all__ = ["MAX_ENUMERATED", "trig_canonical"]

#: Largest number of active non-zero columns whose sign vectors the bound enumerates.
MAX_ENUMERATED = DEFAULT_CONFIG.max_enumerated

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
    subs = {sym: exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}
    raw = [[rationalized(block[r, i], subs) for r in range(3)] for i in range(ncols) if _going(stop)]
    cols = tuple(i for i in range(ncols) if _going(stop) and moving[i] and not all(is_zero(e) for e in raw[i]))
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
    dropped = {chain.stages[i].symbol: fixed_value(*chain.stages[i].range) for i in _rigid_stages(chain, low)}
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
        derivs = [g for v in searched if _going(stop) for g in dag_diff(entries, syms[v])]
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
            hess = [h for j, l in hp for h in dag_diff(derivs[j * n_e : (j + 1) * n_e], syms[searched[l]])]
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
        cap = DEFAULT_CONFIG.max_canonical_terms
        gram.append(sympy.expand(g) if expanded_terms(g, cap) <= cap else g)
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
    derivs = [trig_diff(g, syms[v]) for v in searched for g in gram]
    # compiled in nested harmonic form where shorter (tighter enclosures; derivatives taken before)
    point = compile_nested(gram, searched, chain, syms, deadline)
    box = compile_nested(gram + derivs, searched, chain, syms, deadline) if searched else None
    symmetries = [ssym(v) if chain.stages[chain.variables.index(v)].joint == "revolute" else (False, False) for v in searched]
    # second derivatives for the second-order Taylor bound (capped by size)
    hess_program, hess_pairs = None, ()
    # (in one or two variables the mean-value form converges fast enough: no Hessians)
    k = len(searched)
    # a second derivative is about as large as a first one (the estimate runs 5-10 % high on the
    # suite's arms): skip Hessians estimated past the cap before forming them (they would be dropped)
    if k >= 3 and count_exceeds(derivs, (k + 1) / 2, 1.1 * MAX_HESSIAN_OPS):
        k = 0
    if k >= 3 and time.perf_counter() <= deadline:
        hp = tuple((j, l) for j in range(k) for l in range(j, k))
        hess = [trig_diff(derivs[j * len(gram) + p], syms[searched[l]]) for j, l in hp for p in range(len(gram))]
        if sum(sympy.count_ops(h) for h in hess) <= MAX_HESSIAN_OPS:
            hess_program, hess_pairs = compile_nested(hess, searched, chain, syms, deadline), hp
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


def _sum_sign(entries: list[sympy.Expr], u: sympy.Symbol, v: sympy.Symbol) -> int:
    """+1 if every entry depends on *u* and *v* only through ``u + v`` (equal partial derivatives),
    -1 if only through ``u - v`` (opposite ones), else 0; proven by canonical forms (a size cap
    proves nothing)."""
    for sign in (1, -1):
        for g in entries:
            d = trig_diff(g, u) - sign * trig_diff(g, v)
            if d == 0:
                continue
            if surely_nonzero(d):
                break
            c = canonical_or_none(d, DEFAULT_CONFIG)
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
    raw = [[rationalized(block[r, i], {}) for r in range(3)] for i in range(ncols)]
    scols = tuple(i for i in range(ncols) if moving[i] and not all(is_zero(e) for e in raw[i]))
    low = min(column_stages[i] if column_stages else i for i in scols)
    dropped = {chain.stages[i].symbol: fixed_value(*chain.stages[i].range) for i in _rigid_stages(chain, low)}
    columns = {i: sympy.Matrix([e.xreplace(dropped) for e in raw[i]]) for i in scols}
    flat = [e for c in columns.values() for e in c]
    # constants held as 40-digit decimals (URDF angles, oblique rotations): the near identities'
    # path, where residues of 1e-40 (orthogonality) or of the file's digits (nearly parallel axes)
    # are split off with their bounds (:mod:`.near`); exact constants keep the path below
    ng = None
    if len(scols) <= MAX_ENUMERATED and near.has_long_rationals(flat):
        ng = near.near_gram({i: tuple(columns[i]) for i in scols}, lambda a: expandable(a, DEFAULT_CONFIG),
                            expanded_terms, deadline=deadline)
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
                    gram[(i, j)] = None if sympy.count_ops(g) > DEFAULT_CONFIG.simplify_max_ops else canonical(g, DEFAULT_CONFIG)
                except TooLarge:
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
            held[st.symbol] = fixed_value(*st.range)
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
            if len(sympy.Add.make_args(arg)) > DEFAULT_CONFIG.max_trig_sum or not arg.is_polynomial(*mine):
                return None
            if any(abs(arg.coeff(x)) != 1 for x in arg.free_symbols & mine):
                return None
        e = e.xreplace({a: sympy.expand_trig(a) for a in atoms})
        try:
            P, surds = poly(sympy.expand(e), gens)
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
                    for h, ch, sh in harmonics(a, b):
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
    subs = {sym: exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}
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
    e = rationalized(sympy.sympify(expr), subs)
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
    subs = {sym: exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}

    def length(column: Any) -> float:
        entries = [rationalized(sympy.sympify(e), subs) for e in column]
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
    fixed = {chain.stages[j].symbol: fixed_value(*chain.stages[j].range) for j in _rigid_stages(chain, prep.stage_of(i))}
    entries = [e.xreplace(fixed) for e in prep.column_exprs[c]]
    free: set[sympy.Symbol] = set()
    for e in entries:
        free |= e.free_symbols
    searched = tuple(s.variable for s in chain.stages if s.symbol in free)
    idx = tuple(chain.variables.index(v) for v in searched)
    syms = {s.variable: s.symbol for s in chain.stages}
    derivs = [g for v in searched for g in dag_diff(entries, syms[v])]
    box = compile_intervals(entries + derivs, searched)
    point = compile_intervals(entries, searched)
    out = _Prep(prep.which, (i,), prep.column_dependencies, searched, idx, "gram-numeric", ((0, 0),), box, point, (),
                convex=_convex_flags(entries, searched, syms))
    _COLUMN_CACHE[key] = out
    return out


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
        if not surely_nonzero(moved - g) and canonical_or_none(moved - g, DEFAULT_CONFIG) == 0:
            parity[(i, j)] = 1
        elif i != j and not surely_nonzero(moved + g) and canonical_or_none(moved + g, DEFAULT_CONFIG) == 0:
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


