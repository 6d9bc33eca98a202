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

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import sympy

from kinsens.core.interval import IntervalProgram, compile_intervals
from kinsens.model.chain import Chain
from kinsens.model.symbolic import derive

__all__ = ["MAX_ENUMERATED", "trig_canonical", "prepare_columns"]

#: Largest number of active non-zero columns whose sign vectors the bound enumerates.
MAX_ENUMERATED = 10

_SIMPLIFY_MAX_OPS = 600
#: Above this many operations in the active columns the Gram matrix is not formed symbolically.
_SYMBOLIC_GRAM_MAX_OPS = 600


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


def trig_canonical(e: sympy.Expr) -> sympy.Expr:
    """Canonical form of a polynomial in sines and cosines.

    Expands (``expand_trig`` splits sums of angles) and reduces modulo
    ``cos(a)^2 + sin(a)^2 - 1`` for every angle ``a`` (lex order, cosines
    first: a Groebner basis, so the remainder is canonical and identities such
    as ``l^2 sin^2 + l^2 cos^2 = l^2`` cancel).  Tightens the interval bounds;
    the value is mathematically unchanged.
    """
    if sympy.count_ops(e) > _SIMPLIFY_MAX_OPS:
        return e  # too large to expand cheaply; bounds stay valid, only less tight
    e = sympy.expand(sympy.expand_trig(e))
    angles = sorted({a.args[0] for a in e.atoms(sympy.sin, sympy.cos)}, key=sympy.default_sort_key)
    if not angles:
        return e
    sines = [sympy.sin(a) for a in angles]
    cosines = [sympy.cos(a) for a in angles]
    relations = [c**2 + s**2 - 1 for c, s in zip(cosines, sines)]
    try:
        _, rem = sympy.reduced(e, relations, *cosines, *sines, order="lex")
    except (sympy.PolynomialError, sympy.polys.polyerrors.PolificationFailed, NotImplementedError):
        return e
    return sympy.expand(rem)


def _prepare(chain: Chain, which: str, moving: tuple[bool, ...]) -> _Prep:
    """Symbolic data of one index for the stages flagged *moving* (cached by kinematic form)."""
    key = (_structure_hash(chain), which, moving)
    return _prepare_cached(key, chain)


_PREP_CACHE: dict[Any, _Prep] = {}


def _structure_hash(chain: Chain) -> Any:
    """Key of the kinematic form (what :meth:`Chain.structure` holds), without printing expressions."""
    stages = tuple((s.name, s.joint, s.variable, s.a, s.alpha, s.d, s.theta) for s in chain.stages)
    return (chain.name, chain.convention, chain.base_rotation, tuple(chain.parameters), stages,
            chain.base_transform, chain.tool_transform)


def _prepare_cached(key: Any, chain: Chain) -> _Prep:
    hit = _PREP_CACHE.get(key)
    if hit is not None:
        return hit
    _, which, moving = key
    # the unsimplified derivation is cheap (trigsimp is not); the Gram entries are canonicalized here
    model = derive(chain, simplify=False)
    model.require_closed("the certified worst case (it reads the closed-form Jacobian)")
    block = model.jacobian_w if which == "r" else model.jacobian_v
    return prepare_columns(key, chain, which, [block[:, i] for i in range(chain.n)], moving, tuple(range(chain.n)))


def prepare_columns(
    key: Any,
    chain: Chain,
    which: str,
    all_columns: Sequence[sympy.Matrix],
    moving: tuple[bool, ...],
    column_stages: tuple[int, ...],
) -> _Prep:
    """Symbolic data of one index for any 3 x 1 columns with half-widths (cached under *key*).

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
        The candidate columns (J_w or J_v columns, or error-Jacobian columns),
        in the chain's variable and parameter symbols.
    moving : tuple of bool
        Per column, whether it has a positive half-width.
    column_stages : tuple of int
        Per column, the index of the stage it belongs to (for the rotational
        invariance about the first revolute axis).

    Returns
    -------
    _Prep
        ``cols`` index *all_columns*; the bounders take the half-widths of ``cols``.
    """
    hit = _PREP_CACHE.get(key)
    if hit is not None:
        return hit
    cols = tuple(i for i in range(len(all_columns)) if moving[i] and not all(e == 0 for e in all_columns[i]))
    columns = [sympy.Matrix(all_columns[i]) for i in cols]
    joint = {s.symbol: s.variable for s in chain.stages}
    col_free: set[sympy.Symbol] = set()
    for c in columns:
        col_free |= c.free_symbols
    column_deps = tuple(v for s, v in ((s.symbol, s.variable) for s in chain.stages) if s in col_free)
    pnames = tuple(chain.parameters)
    if not cols:
        prep = _Prep(which, cols, column_deps, (), (), "zero")
    elif len(cols) > MAX_ENUMERATED:
        searched = column_deps
        idx = tuple(chain.variables.index(v) for v in searched)
        entries = [e for c in columns for e in c]
        syms = {v: s for s, v in joint.items()}
        derivs = [sympy.diff(e, syms[v]) for v in searched for e in entries]
        box = compile_intervals(entries + derivs, searched + pnames)
        point = compile_intervals(entries, searched + pnames)
        prep = _Prep(which, cols, column_deps, searched, idx, "first-order", (), box, point, pnames)
    elif sum(sympy.count_ops(e) for c in columns for e in c) > _SYMBOLIC_GRAM_MAX_OPS:
        # large expressions: the Gram matrix and its derivatives are formed in interval arithmetic
        # from the columns and their derivatives (no symbolic expansion, looser in flat directions)
        m = len(cols)
        pairs = tuple((i, j) for i in range(m) for j in range(i, m))
        searched = column_deps
        # the first revolute stage turns everything above it rigidly about a fixed axis: when no active
        # column lies below it, the Gram matrix (hence sigma) does not depend on its variable
        first_rev = next((i for i, st in enumerate(chain.stages) if st.joint == "revolute"), None)
        entries = [e for c in columns for e in c]
        if first_rev is not None and min(column_stages[i] for i in cols) >= first_rev and chain.variables[first_rev] in searched:
            st = chain.stages[first_rev]
            searched = tuple(v for v in searched if v != st.variable)
            fixed = sympy.Float(0.5 * (st.range[0] + st.range[1]))  # any value: it is set at mid-travel
            entries = [e.xreplace({st.symbol: fixed}) for e in entries]
        idx = tuple(chain.variables.index(v) for v in searched)
        syms = {v: s for s, v in joint.items()}
        derivs = [sympy.diff(e, syms[v]) for v in searched for e in entries]
        box = compile_intervals(entries + derivs, searched + pnames)
        point = compile_intervals(entries, searched + pnames)
        prep = _Prep(which, cols, column_deps, searched, idx, "gram-numeric", pairs, box, point, pnames)
    else:
        m = len(cols)
        pairs = tuple((i, j) for i in range(m) for j in range(i, m))
        gram = [trig_canonical((columns[i].T * columns[j])[0, 0]) for i, j in pairs]
        free: set[sympy.Symbol] = set()
        for g in gram:
            free |= g.free_symbols
        searched = tuple(v for s, v in joint.items() if s in free)
        idx = tuple(chain.variables.index(v) for v in searched)
        syms = {v: s for s, v in joint.items()}
        derivs = [sympy.diff(g, syms[v]) for v in searched for g in gram]
        point = compile_intervals(gram, searched + pnames)
        box = compile_intervals(gram + derivs, searched + pnames) if searched else None
        symmetries = tuple(
            (_gram_symmetry(gram, pairs, m, syms[v], syms[v] + sympy.pi), _gram_symmetry(gram, pairs, m, syms[v], -syms[v]))
            if chain.stages[chain.variables.index(v)].joint == "revolute"
            else (False, False)
            for v in searched
        )
        prep = _Prep(
            which, cols, column_deps, searched, idx, "gram" if searched else "constant", pairs, box, point, pnames, symmetries
        )
    _PREP_CACHE[key] = prep
    return prep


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
        if trig_canonical(moved - g) == 0:
            parity[(i, j)] = 1
        elif i != j and trig_canonical(moved + g) == 0:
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


