"""Reach: proven bounds of the columns' lengths over the travels, from the link lengths alone.

The search's cheapest ceilings: ``|J_i| <= b_i`` for every column
(:func:`column_reach`), from the translations of the placements, the motions
of the prismatic stages and the tool offset (:func:`reach_from`), never from a
search.  Where they are not tight enough a column's norm is searched on its own
(:func:`column_norm_prep`): it is invariant under the motion of the stages at or
below it, so only the variables of the stages above are searched.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
import sympy

from kinsens.analysis.worstcase.config import SearchConfig
from kinsens.analysis.worstcase.derivatives import dag_diff
from kinsens.analysis.worstcase.exact import exact_number, fixed_value, rationalized
from kinsens.analysis.worstcase.prep import FirstOrderPrep, NumericGramPrep
from kinsens.analysis.worstcase.structure import convex_flags, rigid_stages
from kinsens.core.interval import Interval, compile_intervals
from kinsens.model.chain import Chain

__all__ = ["column_reach", "reach_from", "column_norm_prep", "clear_column_cache"]


@lru_cache(maxsize=4096)
def column_reach(chain: Chain, which: str, i: int) -> float:
    """A proven upper bound of ``max |J_i|`` over the travels from the link lengths (inf when it does not apply).

    For a revolute stage ``|J_w,i| = |dm/dq|`` (``m`` its motion) and
    ``|J_v,i| <= |dm/dq| |p - o|`` with ``o`` the origin of its frame, on its
    axis, and ``|p - o|`` bounded by :func:`reach_from` of the stage above.
    For a prismatic stage ``|J_v,i| = |dm/dq|`` and ``J_w,i = 0``.
    """
    subs = {sym: exact_number(chain.parameters[sym.name]) for sym in chain.parameter_symbols}
    st = chain.stages[i]
    try:
        rate = _max_abs_over_travel(st.rate, st, subs)
        if st.joint == "revolute":
            if which == "r":
                return rate
            return float(np.nextafter(rate * reach_from(chain, i + 1) * (1 + 1e-12), np.inf))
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


def reach_from(chain: Chain, i: int) -> float:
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
    """The terms of stage *j* in :func:`reach_from`, in order (``j = n``: the tool's); cached, since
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


#: (id of the preparation, column, the config's preparation key) -> (the preparation, kept alive
#: so that its id is not reused, and the column's own preparation)
_COLUMN_CACHE: dict[Any, tuple[FirstOrderPrep, NumericGramPrep]] = {}


def clear_column_cache() -> None:
    """Forget the columns' own preparations (:func:`column_norm_prep`)."""
    _COLUMN_CACHE.clear()


def column_norm_prep(prep: FirstOrderPrep, chain: Chain, c: int, config: SearchConfig) -> NumericGramPrep:
    """Numeric preparation of ``|J_i|^2`` for the active column number *c* of *prep* (one-column Gram matrix).

    The norm of column i is invariant under the motion of stages 0..i (rigid
    motions of everything it depends on), so those variables are fixed and
    only the stages above are searched.
    """
    key = (id(prep), c, config.preparation_key())
    hit = _COLUMN_CACHE.get(key)
    if hit is not None and hit[0] is prep:
        return hit[1]
    i = prep.cols[c]
    fixed = {chain.stages[j].symbol: fixed_value(*chain.stages[j].range) for j in rigid_stages(chain, prep.stage_of(i))}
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
    out = NumericGramPrep(which=prep.which, cols=(i,), column_dependencies=prep.column_dependencies, searched=searched,
                          searched_idx=idx, pairs=((0, 0),), point_program=point, box_program=box,
                          convex=convex_flags(entries, searched, syms, config))
    _COLUMN_CACHE[key] = (prep, out)
    return out
