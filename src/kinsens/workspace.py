"""Certified worst case of the sensitivity indices over the workspace.

:func:`worst_case` maximizes ``sigma_r(q) = max ||J_w(q) rho||`` and
``sigma_p(q) = max ||J_v(q) rho||`` (``|rho_i| <= repeatability_i`` of the
active stages) over the box of joint travels and returns, for each index, the
maximum, a configuration attaining it, and an upper bound proven over the
whole box.

Method
------
For one index write ``G(q) = J_x(q)[:, A] diag(rho_A)`` (3 x m, the active
non-zero columns) and ``M(q) = J_x^T J_x`` restricted to ``A`` (the Gram
matrix of the columns).  For a sign vector ``s``,
``F_s(q) = ||G(q) s||^2 = sum_ij s_i s_j rho_i rho_j M_ij(q)`` and
``sigma(q)^2 = max_s F_s(q)`` (the maximum of the convex norm over the box
``|rho_i| <= rho_i`` is at a vertex).  ``M`` is formed symbolically from the
unsimplified derivation and brought to a canonical form (polynomial in sines
and cosines reduced modulo ``sin^2 + cos^2 = 1``, :func:`trig_canonical`), so
identities cancel; the indices depend only on the joint variables left in
``M`` (a subset of those of the active columns), so only these are searched;
the others are set at the middle of their travel.

Branch and bound over the box of searched variables, with, per sub-box ``B``
(centre ``c``, half-widths ``h``) and sign vector ``s``, the upper bound

    F_s(B) <= min( F_s[B],  F_s(c) + sum_k |dF_s/dq_k [B]| h_k )

(interval enclosure and centred mean-value form; ``dM/dq`` is derived
symbolically, everything is evaluated in outward-rounded interval arithmetic,
:mod:`kinsens.interval`, so the bound is rigorous including rounding).  The
mean-value form's gap shrinks quadratically with the box size, so the
relative gap reaches 1e-6 after about ten levels of subdivision.  Each round
splits the best boxes in four along the variable contributing most to the
mean-value term.  Sign vectors whose bound falls within the tolerance of the
incumbent are dropped for the box and all its children (their largest bound
is kept for the final bound); boxes with no sign vector left are discarded.
Lower bounds: the rigorous lower end of ``F(c)`` at every box centre, a seed
grid, and a bounded multi-scale compass search from the best point.  The
reported value is always ``sigma`` computed at the returned configuration
(:func:`kinsens.sensitivity.sigma`).

Large column expressions (general revolute chains) are not expanded: ``M``
and ``dM/dq`` are then formed in interval arithmetic from the columns and
their derivatives (``"gram-numeric"``; the first revolute stage's variable is
dropped when no active column lies below it, by rotational invariance).
With more than :data:`MAX_ENUMERATED` active columns the sign vectors are not
enumerated; the bound is then first order, ``sigma(B) <= sigma(c) +
sum_i rho_i ||J_i[B] - J_i(c)||`` with ``sigma(c)`` exact (zonotope method),
which converges more slowly.  In every case the search stops at the time
budget with a valid bound and the gap; ``certified`` is true only if the gap
closed to :data:`RTOL`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy

from .chain import Chain
from .interval import Interval, IntervalProgram, compile_intervals
from .symbolic import derive

__all__ = ["WorstCase", "IndexMax", "worst_case", "prepare", "maximize_index", "trig_canonical", "cli_sigma", "MAX_ENUMERATED", "RTOL"]

#: A zero maximum counts as certified when its bound is at most this (SI: metres or radians),
#: far below any physical error; outward rounding of F = sigma^2 leaves bounds of ~1e-150.
ZERO_BOUND = 1e-30
#: Relative gap ``(bound - value) / value`` at which a maximum counts as certified.
RTOL = 1e-6
#: Largest number of active non-zero columns whose sign vectors the bound enumerates.
MAX_ENUMERATED = 10

_U = 2.0**-53
_SIMPLIFY_MAX_OPS = 600
#: Above this many operations in the active columns the Gram matrix is not formed symbolically.
_SYMBOLIC_GRAM_MAX_OPS = 600
_WAYS = 4
#: Box-times-sign-vector evaluations per branch-and-bound round.
_ROUND_WORK = 1 << 17
_RAD_TO_MDEG = 180.0 / math.pi * 1e3


# ---------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class IndexMax:
    """Maximum of one index (sigma_r or sigma_p) over the workspace.

    Attributes
    ----------
    value : float
        ``sigma`` at :attr:`q` (rad for sigma_r, m for sigma_p).
    bound : float
        Proven upper bound of the index over the whole box of travels.
    q : Mapping[str, float]
        Full in-range configuration (variable -> SI value) attaining :attr:`value`.
    certified : bool
        ``(bound - value) / value <= RTOL`` (0 with a bound <= ZERO_BOUND counts as certified).
    gap : float
        ``(bound - value) / value`` (0 when both are 0).
    searched : tuple of str
        Variables searched (those the Gram matrix of the active columns depends on).
    column_dependencies : tuple of str
        Variables the active columns of the Jacobian block depend on.
    boxes : int
        Boxes evaluated.
    method : str
        ``"zero"``, ``"constant"``, ``"gram"`` (sign vectors enumerated, Gram matrix
        symbolic), ``"gram-numeric"`` (Gram matrix formed in interval arithmetic
        from large column expressions) or ``"first-order"`` (many columns).
    seconds : float
        Wall time.
    """

    value: float
    bound: float
    q: Mapping[str, float]
    certified: bool
    gap: float
    searched: tuple[str, ...]
    column_dependencies: tuple[str, ...]
    boxes: int
    method: str
    seconds: float


@dataclass(frozen=True)
class WorstCase:
    """Certified worst case of sigma_r and sigma_p over the workspace.

    Attributes
    ----------
    chain : str
        Chain name.
    active : tuple of str
        Active stage names (the others are locked and contribute no error).
    sigma_r, sigma_p : float
        Maximum rotation (rad) and point displacement (m), each computed by
        :func:`kinsens.sensitivity.sigma` at :attr:`q_r` / :attr:`q_p`.
    q_r, q_p : Mapping[str, float]
        Full in-range configurations (variable -> SI value) attaining them.
    bound_r, bound_p : float
        Upper bounds proven over the whole box of travels (rad, m).
    certified : bool
        Both relative gaps ``(bound - value) / value`` are <= :data:`RTOL`.
    r, p : IndexMax
        The details of each index (gap, searched variables, boxes, method, time).
    seconds : float
        Total wall time.
    """

    chain: str
    active: tuple[str, ...]
    sigma_r: float
    sigma_p: float
    q_r: Mapping[str, float]
    q_p: Mapping[str, float]
    bound_r: float
    bound_p: float
    certified: bool
    r: IndexMax = field(repr=False)
    p: IndexMax = field(repr=False)
    seconds: float = 0.0

    @property
    def gap(self) -> float:
        """Largest relative gap of the two indices."""
        return max(self.r.gap, self.p.gap)

    @property
    def gap_r(self) -> float:
        return self.r.gap

    @property
    def gap_p(self) -> float:
        return self.p.gap

    @property
    def searched_r(self) -> tuple[str, ...]:
        return self.r.searched

    @property
    def searched_p(self) -> tuple[str, ...]:
        return self.p.searched

    @property
    def boxes(self) -> int:
        return self.r.boxes + self.p.boxes


# ---------------------------------------------------------------------------
# symbolic preparation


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
    return (chain.name, chain.convention, chain.base_rotation, tuple(chain.parameters), stages)


def _prepare_cached(key: Any, chain: Chain) -> _Prep:
    hit = _PREP_CACHE.get(key)
    if hit is not None:
        return hit
    _, which, moving = key
    # the unsimplified derivation is cheap (trigsimp is not); the Gram entries are canonicalized here
    model = derive(chain, simplify=False)
    block = model.jacobian_w if which == "r" else model.jacobian_v
    cols = tuple(i for i in range(chain.n) if moving[i] and not all(e == 0 for e in block[:, i]))
    columns = [sympy.Matrix(block[:, i]) for i in cols]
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
        if first_rev is not None and min(cols) >= first_rev and chain.variables[first_rev] in searched:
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


# ---------------------------------------------------------------------------
# numeric bounds


class _GramBounder:
    """Bounds of ``F_s = ||G s||^2`` over batches of boxes (sign vectors enumerated)."""

    def __init__(self, prep: _Prep, rho: np.ndarray, pvals: list[Interval]):
        m = len(prep.cols)
        self.pvals = pvals
        self.prep = prep
        self.k = len(prep.searched)
        self.P = len(prep.pairs)
        # sign vectors with s_0 = +1 (F_s = F_{-s})
        ns = 1 << (m - 1)
        bits = (np.arange(ns)[:, None] >> np.arange(m - 1)[None, :]) & 1
        signs = np.hstack([np.ones((ns, 1)), 1.0 - 2.0 * bits])
        self.signs = signs
        coef = np.empty((ns, self.P))
        for p, (i, j) in enumerate(prep.pairs):
            coef[:, p] = rho[i] * rho[j] * (1.0 if i == j else 2.0 * signs[:, i] * signs[:, j])
        self.cp = np.maximum(coef, 0.0).T
        self.cn = np.minimum(coef, 0.0).T
        self.ca = np.abs(coef).T
        self.ns = ns
        self.pad = (2 * self.P + 8) * 2.0 * _U

    def _combine(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Enclosure of ``coef @ w`` for ``w`` in ``[lo, hi]`` (..., P) -> (..., nS)."""
        mag = np.maximum(np.abs(lo), np.abs(hi))
        err = self.pad * (mag @ self.ca) + 1e-300
        up = hi @ self.cp + lo @ self.cn
        dn = lo @ self.cp + hi @ self.cn
        return np.nextafter(dn - err, -np.inf), np.nextafter(up + err, np.inf)

    def _gram(self, program: IntervalProgram, X: list[Interval], n: int) -> list[tuple[np.ndarray, np.ndarray]]:
        out = program(*X, *self.pvals, shape=(n,), broadcast=False)
        # stack by blocks of P (assignment broadcasts constant entries)
        res = []
        for b in range(len(out) // self.P):
            lo = np.empty((n, self.P))
            hi = np.empty((n, self.P))
            for j, c in enumerate(out[b * self.P : (b + 1) * self.P]):
                lo[:, j] = c.lo
                hi[:, j] = c.hi
            res.append((lo, hi))
        return res

    def point_lower(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rigorous lower ends and upper ends of ``max_s F_s`` at points C (N, k) -> (N,), (N,)."""
        n = C.shape[0]
        X = [Interval.point(C[:, j]) for j in range(self.k)]
        if self.k == 0:
            X = []
        ((lo, hi),) = self._gram(self.prep.point_program, X, n)
        flo, fhi = self._combine(lo, hi)
        return flo.max(axis=1), fhi.max(axis=1)

    def boxes(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bounds over boxes ``[lo, hi]`` (N, k).

        Returns
        -------
        ub : (N, nS) upper bounds of F_s over each box
        lower : (N,) rigorous lower bounds of max_s F_s at the centres
        centres : (N, k)
        score : (N, nS, k) contribution of each variable to the mean-value term
        """
        n = lo.shape[0]
        c = 0.5 * (lo + hi)
        c = np.minimum(np.maximum(c, lo), hi)
        h = np.maximum(np.nextafter(hi - c, np.inf), np.nextafter(c - lo, np.inf))
        # one program call for the boxes and their centres (stacked; the derivatives at the centres are unused)
        X = [Interval(np.concatenate([lo[:, j], c[:, j]]), np.concatenate([hi[:, j], c[:, j]])) for j in range(self.k)]
        both = self._gram(self.prep.box_program, X, 2 * n)
        blocks = [(blo[:n], bhi[:n]) for blo, bhi in both]
        (glo, ghi) = blocks[0]
        _, fb_hi = self._combine(glo, ghi)
        fc_lo, fc_hi = self._combine(both[0][0][n:], both[0][1][n:])
        score = np.empty((n, self.ns, self.k))
        for j in range(self.k):
            dlo, dhi = blocks[1 + j]
            d_lo, d_hi = self._combine(dlo, dhi)
            score[:, :, j] = np.maximum(np.abs(d_lo), np.abs(d_hi)) * h[:, j : j + 1]
        terms = score.sum(axis=2)
        mv = fc_hi + terms
        # rounding of the k products, the sums and the addition: relative to the magnitudes summed
        mv = np.nextafter(mv + (np.abs(fc_hi) + terms) * ((self.k + 2) * 2.0 * _U) + 1e-300, np.inf)
        ub = np.minimum(fb_hi, mv)
        return ub, fc_lo.max(axis=1), c, score


class _NumericGramBounder(_GramBounder):
    """As :class:`_GramBounder`, with ``M = G^T G`` and ``dM/dq`` formed from interval columns."""

    def __init__(self, prep: _Prep, rho: np.ndarray, pvals: list[Interval]):
        super().__init__(prep, rho, pvals)
        self.m = len(prep.cols)
        self.I = np.array([i for i, _ in prep.pairs])
        self.J = np.array([j for _, j in prep.pairs])
        self.diag = self.I == self.J

    def _gram(self, program: IntervalProgram, X: list[Interval], n: int) -> list[tuple[np.ndarray, np.ndarray]]:
        out = program(*X, *self.pvals, shape=(n,), broadcast=False)
        size = 3 * self.m
        blocks = []
        for b in range(len(out) // size):
            lo = np.empty((n, size))
            hi = np.empty((n, size))
            for j, c in enumerate(out[b * size : (b + 1) * size]):
                lo[:, j] = c.lo
                hi[:, j] = c.hi
            # entries were listed column by column: (n, m, 3) -> (n, 3, m)
            blocks.append(Interval(lo.reshape(n, self.m, 3).transpose(0, 2, 1), hi.reshape(n, self.m, 3).transpose(0, 2, 1)))
        col = blocks[0]
        A, B = col[:, :, self.I], col[:, :, self.J]
        sq = A**2
        prod = A * B
        prod = Interval(np.where(self.diag, sq.lo, prod.lo), np.where(self.diag, sq.hi, prod.hi))
        res = [self._sum3(prod)]
        for d in blocks[1:]:
            dA, dB = d[:, :, self.I], d[:, :, self.J]
            res.append(self._sum3(dA * B + A * dB))
        return res

    @staticmethod
    def _sum3(x: Interval) -> tuple[np.ndarray, np.ndarray]:
        s = x[:, 0] + x[:, 1] + x[:, 2]
        return s.lo, s.hi


class _FirstOrderBounder:
    """First-order bounds of sigma (not squared) for many active columns."""

    def __init__(self, prep: _Prep, rho: np.ndarray, pvals: list[Interval]):
        self.pvals = pvals
        self.prep = prep
        self.k = len(prep.searched)
        self.m = len(prep.cols)
        self.rho = rho
        self.ns = 1

    def _J(self, program: IntervalProgram, X: list[Interval], n: int, blocks: int) -> list[tuple[np.ndarray, np.ndarray]]:
        out = program(*X, *self.pvals, shape=(n,))
        size = 3 * self.m
        res = []
        for b in range(blocks):
            chunk = out[b * size : (b + 1) * size]
            lo = np.stack([c.lo for c in chunk], axis=-1).reshape(n, self.m, 3)
            hi = np.stack([c.hi for c in chunk], axis=-1).reshape(n, self.m, 3)
            res.append((lo.transpose(0, 2, 1), hi.transpose(0, 2, 1)))
        return res

    def _sigma_centre(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = C.shape[0]
        X = [Interval.point(C[:, j]) for j in range(self.k)]
        ((lo, hi),) = self._J(self.prep.point_program, X, n, 1)
        mid = 0.5 * (lo + hi)
        rad = np.nextafter(np.maximum(hi - mid, mid - lo), np.inf)
        val = _exact_sigma(mid, self.rho)
        slack = (np.sqrt((rad**2).sum(axis=1)) * self.rho[None, :]).sum(axis=1)
        return val * (1 - 1e-12) - slack, val * (1 + 1e-12) + slack

    def point_lower(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._sigma_centre(C)

    def boxes(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = lo.shape[0]
        c = np.minimum(np.maximum(0.5 * (lo + hi), lo), hi)
        h = np.maximum(np.nextafter(hi - c, np.inf), np.nextafter(c - lo, np.inf))
        Xb = [Interval(lo[:, j], hi[:, j]) for j in range(self.k)]
        blocks = self._J(self.prep.box_program, Xb, n, 1 + self.k)
        per = np.zeros((n, self.k, 3, self.m))
        for j in range(self.k):
            dlo, dhi = blocks[1 + j]
            per[:, j] = np.maximum(np.abs(dlo), np.abs(dhi)) * h[:, j, None, None]
        dev = per.sum(axis=1)  # (n, 3, m) bound of |J(q) - J(c)| entrywise
        e = np.sqrt((dev**2).sum(axis=1)) * (1 + 1e-14)  # (n, m)
        s_lo, s_hi = self._sigma_centre(c)
        ub = s_hi + (e * self.rho[None, :]).sum(axis=1) * (1 + 1e-14)
        # score: contribution of each variable
        score = (np.sqrt((per**2).sum(axis=2)) * self.rho[None, None, :]).sum(axis=2)
        return ub[:, None], s_lo, c, score[:, None, :]


def _exact_sigma(J: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """``max ||J rho||`` over the box, J (N, 3, m) -> (N,), by :func:`kinsens.sensitivity.sigma_from_jacobian`."""
    from .sensitivity import sigma_from_jacobian

    n, _, m = J.shape
    J6 = np.zeros((n, 6, m))
    J6[:, 3:, :] = J
    return np.asarray(sigma_from_jacobian(J6, rho))[:, 0]


# ---------------------------------------------------------------------------
# branch and bound


def _seed_grid(lo: np.ndarray, hi: np.ndarray, total: int = 512) -> np.ndarray:
    """Seed points for the incumbent: a grid (few variables) or reproducible pseudo-random points."""
    k = lo.size
    if 3**k > total:
        rng = np.random.default_rng(0)
        pts = lo + rng.random((total, k)) * (hi - lo)
        return np.vstack([0.5 * (lo + hi), pts])
    g = max(3, int(total ** (1.0 / k)))
    axes = [np.linspace(lo[j], hi[j], g) for j in range(k)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)


def _local_search(
    bounder: Any, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, rounds: int = 15, deadline: float = math.inf
) -> np.ndarray:
    """Bounded multi-scale compass search for a local maximum from *x0*.

    Each round evaluates, in one batch, steps of 2**-j (j = 0..44) of the
    travel along every coordinate direction and its opposite, and moves to
    the best point; it stops when no step improves.
    """
    k = lo.size
    scale = hi - lo
    steps = 2.0 ** -np.arange(45)
    dirs = np.vstack([np.eye(k), -np.eye(k)]) * scale[None, :]
    offsets = (steps[:, None, None] * dirs[None, :, :]).reshape(-1, k)
    x = x0.copy()
    flo, fhi = bounder.point_lower(x[None, :])
    fx = 0.5 * (flo[0] + fhi[0])
    for _ in range(rounds):
        if time.perf_counter() > deadline:
            break
        cand = np.clip(x[None, :] + offsets, lo, hi)
        clo, chi = bounder.point_lower(cand)
        vals = 0.5 * (clo + chi)
        j = int(np.argmax(vals))
        if not vals[j] > fx:
            break
        x, fx = cand[j], vals[j]
    return x


@dataclass
class _BBResult:
    q: np.ndarray
    lower: float
    bound: float
    boxes: int
    finished: bool


def _branch_and_bound(bounder: Any, lo0: np.ndarray, hi0: np.ndarray, deadline: float, rtol: float) -> _BBResult:
    """Maximize the bounder's objective over the box ``[lo0, hi0]`` (vectorized best-first).

    The queue holds boxes with, per box, the sign vectors still alive and the
    largest upper bound among them.  Each round bisects the best boxes
    (along the variable contributing most to the mean-value term), bounds the
    children, raises the incumbent with their centres, and drops sign vectors
    (and boxes) whose bound is within ``rtol`` of the incumbent; the largest
    dropped bound is kept (``settled``) so the final bound covers everything.
    """
    k = lo0.size
    seeds = _seed_grid(lo0, hi0)
    s_lo, _ = bounder.point_lower(seeds)
    best = int(np.argmax(s_lo))
    inc, inc_q = float(s_lo[best]), seeds[best].copy()
    start = time.perf_counter()
    x = _local_search(bounder, inc_q, lo0, hi0, deadline=start + 0.1 * max(deadline - start, 0.0))
    x_lo, _ = bounder.point_lower(x[None, :])
    if x_lo[0] > inc:
        inc, inc_q = float(x_lo[0]), x
    settled = -np.inf
    Qlo, Qhi = lo0[None, :].copy(), hi0[None, :].copy()
    Qmask = np.ones((1, bounder.ns), dtype=bool)
    Qub = np.full(1, np.inf)
    Qdim = np.zeros(1, dtype=int)
    boxes = 0
    ways = _WAYS
    # boxes split per round: a fixed amount of work (boxes x sign vectors), never a timing, so the
    # search visits the same boxes in the same order on any machine and under any load
    batch = int(min(1024, max(8, _ROUND_WORK // (ways * max(bounder.ns, 1)))))
    finished = True
    first = True
    while Qub.size:
        if not first and (time.perf_counter() > deadline or Qub.size * max(bounder.ns, 8) > 40_000_000):
            finished = False
            break
        if first:
            lo, hi, masks = Qlo, Qhi, Qmask
            Qlo, Qhi = np.empty((0, k)), np.empty((0, k))
            Qmask, Qub, Qdim = np.empty((0, bounder.ns), dtype=bool), np.empty(0), np.empty(0, dtype=int)
            first = False
        else:
            if Qub.size > batch:
                sel = np.argpartition(-Qub, batch)[:batch]
                rest = np.ones(Qub.size, dtype=bool)
                rest[sel] = False
            else:
                sel = np.arange(Qub.size)
                rest = np.zeros(Qub.size, dtype=bool)
            plo, phi, pm, pd = Qlo[sel], Qhi[sel], Qmask[sel], Qdim[sel]
            Qlo, Qhi, Qmask, Qub, Qdim = Qlo[rest], Qhi[rest], Qmask[rest], Qub[rest], Qdim[rest]
            n = plo.shape[0]
            rows = np.arange(n)
            # split into `ways` equal parts along the chosen variable (fewer rounds, same soundness:
            # the parts share their end points, so they cover the box)
            a, b = plo[rows, pd], phi[rows, pd]
            cuts = [a] + [a + (b - a) * (j / ways) for j in range(1, ways)] + [b]
            lo = np.repeat(plo, ways, axis=0)
            hi = np.repeat(phi, ways, axis=0)
            for j in range(ways):
                lo[ways * rows + j, pd] = cuts[j]
                hi[ways * rows + j, pd] = cuts[j + 1]
            masks = np.repeat(pm, ways, axis=0)
        ub, c_lo, cen, score = bounder.boxes(lo, hi)
        boxes += lo.shape[0]
        j = int(np.argmax(c_lo))
        if c_lo[j] > inc:
            inc, inc_q = float(c_lo[j]), cen[j].copy()
        thresh = inc * (1.0 + rtol)
        ub = np.where(masks, ub, -np.inf)
        keep = ub > thresh
        dropped = masks & ~keep
        if dropped.any():
            settled = max(settled, float(ub[dropped].max()))
        alive = keep.any(axis=1)
        if alive.any():
            kp = keep[alive]
            u = np.where(kp, ub[alive], -np.inf).max(axis=1)
            sc = np.where(kp[:, :, None], score[alive], -np.inf).max(axis=1)
            dim = np.argmax(sc, axis=1) if k else np.zeros(u.size, dtype=int)
            Qlo = np.vstack([Qlo, lo[alive]])
            Qhi = np.vstack([Qhi, hi[alive]])
            Qmask = np.vstack([Qmask, kp])
            Qub = np.concatenate([Qub, u])
            Qdim = np.concatenate([Qdim, dim])
        # re-prune the queue against the (possibly raised) incumbent
        low = Qub <= thresh
        if low.any():
            settled = max(settled, float(Qub[low].max()))
            Qlo, Qhi, Qmask, Qub, Qdim = Qlo[~low], Qhi[~low], Qmask[~low], Qub[~low], Qdim[~low]
    rest_ub = float(Qub.max()) if Qub.size else -np.inf
    # polish the incumbent (a little past the deadline at most)
    x = _local_search(bounder, inc_q, lo0, hi0, deadline=max(deadline, time.perf_counter()) + 0.05 * max(deadline - start, 0.0))
    x_lo, _ = bounder.point_lower(x[None, :])
    if x_lo[0] > inc:
        inc, inc_q = float(x_lo[0]), x
    bound = max(inc, settled, rest_ub)
    return _BBResult(inc_q, inc, bound, boxes, finished and Qub.size == 0)


# ---------------------------------------------------------------------------
# public API


def _sigma_values(chain: Chain, q: np.ndarray, active: tuple[str, ...]) -> tuple[float, float]:
    """(sigma_r, sigma_p) at one configuration by :func:`kinsens.sensitivity.sigma`."""
    from .sensitivity import sigma

    sr, sp = sigma(chain, q, active=active)
    return float(sr), float(sp)


def maximize_index(
    chain: Chain,
    which: str,
    active: str | Iterable[str] | None = None,
    *,
    time_budget: float = 5.0,
    evaluate: bool = True,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    rtol: float = RTOL,
) -> IndexMax:
    """Certified maximum of one index over the workspace.

    Parameters
    ----------
    chain : Chain
    which : {"r", "p"}
        ``"r"``: sigma_r from J_w (rad); ``"p"``: sigma_p from J_v (m).
    active : None, scenario name or stage names
    time_budget : float
        Seconds for the branch and bound.
    evaluate : bool, default True
        Compute the value with :func:`kinsens.sensitivity.sigma` at the
        returned configuration (else the rigorous lower bound from the Gram
        evaluation at that configuration, which agrees to rounding).
    ranges : mapping variable -> (lo, hi), optional
        Travels (SI) replacing the chain's for some variables (what-if studies).
    rtol : float, default RTOL
        Relative gap at which the search stops (``certified`` is still judged
        against :data:`RTOL`).

    Returns
    -------
    IndexMax
    """
    if which not in ("r", "p"):
        raise ValueError("which must be 'r' or 'p'")
    t0 = time.perf_counter()
    names = chain.resolve_active(active)
    rho_all = np.asarray(chain.rho(names), dtype=float)
    prep = _prepare(chain, which, tuple(bool(r > 0) for r in rho_all))
    pvals = [Interval.point(float(chain.parameters[p])) for p in prep.parameters]
    rho = rho_all[list(prep.cols)]
    box = np.asarray(chain.ranges, dtype=float)
    for var, (lo, hi) in (ranges or {}).items():
        i = chain.variables.index(var)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"bad range for {var}: {(lo, hi)}")
        box[i] = (lo, hi)
    q = 0.5 * (box[:, 0] + box[:, 1])
    boxes = 0
    if prep.method == "zero":
        lower = bound = 0.0
        finished = True
        sq = False
    else:
        bounder: Any = (
            _GramBounder(prep, rho, pvals)
            if prep.method in ("gram", "constant")
            else _NumericGramBounder(prep, rho, pvals)
            if prep.method == "gram-numeric"
            else _FirstOrderBounder(prep, rho, pvals)
        )
        sq = prep.method != "first-order"
        if prep.method == "constant" or not prep.searched:
            lo_, hi_ = bounder.point_lower(np.zeros((1, 0)))
            lower, bound, finished, boxes = float(lo_[0]), float(hi_[0]), True, 1
        else:
            idx = list(prep.searched_idx)
            lo0, hi0 = box[idx, 0].copy(), box[idx, 1].copy()
            # symmetries of the Gram matrix shrink the box without changing the maximum
            for k, (shift_pi, even) in enumerate(prep.symmetries):
                lo0[k], hi0[k] = _reduce_range(float(lo0[k]), float(hi0[k]), shift_pi, even)
            # stop tolerance on the objective: F = sigma^2 (gram) or sigma (first order)
            tol = 1.6 * rtol if sq else 0.8 * rtol
            # the symbolic preparation cannot be interrupted: leave the search at least a fifth of the budget
            deadline = max(t0 + time_budget, time.perf_counter() + 0.2 * time_budget)
            res = _branch_and_bound(bounder, lo0, hi0, deadline, tol)
            q[idx] = res.q
            lower, bound, finished, boxes = res.lower, res.bound, res.finished, res.boxes
    if sq:
        lower_s = math.sqrt(max(lower, 0.0))
        bound_s = float(np.nextafter(math.sqrt(max(bound, 0.0)), np.inf)) if bound > 0 else 0.0
    else:
        lower_s, bound_s = max(lower, 0.0), max(bound, 0.0)
    if evaluate:
        sr, sp = _sigma_values(chain, q, names)
        value = sr if which == "r" else sp
    else:
        value = lower_s
    bound_s = max(bound_s, value)
    if value > 0:
        gap = (bound_s - value) / value
    else:
        # a zero maximum: the bound is rounding dust (padding of ~1e-300 in F = sigma^2) or not
        gap = 0.0 if bound_s <= ZERO_BOUND else math.inf
    certified = gap <= RTOL
    return IndexMax(
        value=value,
        bound=bound_s,
        q={v: float(x) for v, x in zip(chain.variables, q)},
        certified=bool(certified),
        gap=float(gap),
        searched=prep.searched,
        column_dependencies=prep.column_dependencies,
        boxes=boxes,
        method=prep.method,
        seconds=time.perf_counter() - t0,
    )


def prepare(chain: Chain, active: str | Iterable[str] | None = None) -> None:
    """Do (and cache) the symbolic preparation of both indices of *chain* for *active*.

    :func:`worst_case` does it on first use; calling it ahead (for example
    before forking workers) moves the cost out of the timed or parallel part.
    """
    names = chain.resolve_active(active)
    moving = tuple(r > 0 for r in chain.rho(names))
    for which in ("r", "p"):
        _prepare(chain, which, moving)


def worst_case(chain: Chain, active: str | Iterable[str] | None = None, *, time_budget: float = 10.0) -> WorstCase:
    """Certified worst case of sigma_r and sigma_p over the workspace.

    Parameters
    ----------
    chain : Chain
        The chain; its stage travels (``range``) define the workspace box.
    active : None, str or iterable of str
        None (every stage), a scenario name, or stage names; locked stages
        contribute no error.
    time_budget : float, default 10.0
        Seconds for both searches together (half for sigma_r first, the rest
        for sigma_p).  Chains whose Jacobian depends on up to 3 variables
        certify in well under a second.

    Returns
    -------
    WorstCase
        Values (rad, m), in-range configurations attaining them, proven
        bounds over the whole box, and ``certified``.

    Raises
    ------
    UsageError
        For an unknown scenario or stage name.
    """
    t0 = time.perf_counter()
    names = chain.resolve_active(active)
    r = maximize_index(chain, "r", names, time_budget=0.5 * time_budget)
    remaining = max(time_budget - (time.perf_counter() - t0), 0.05 * time_budget)
    p = maximize_index(chain, "p", names, time_budget=remaining)
    return WorstCase(
        chain=chain.name,
        active=names,
        sigma_r=r.value,
        sigma_p=p.value,
        q_r=r.q,
        q_p=p.q,
        bound_r=r.bound,
        bound_p=p.bound,
        certified=r.certified and p.certified,
        r=r,
        p=p,
        seconds=time.perf_counter() - t0,
    )


# ---------------------------------------------------------------------------
# command line


def _fmt_q(chain: Chain, q: Mapping[str, float]) -> str:
    parts = []
    for s in chain.stages:
        v = q[s.variable]
        parts.append(f"{s.variable}={math.degrees(v):.4f} deg" if s.joint == "revolute" else f"{s.variable}={v * 1e3:.4f} mm")
    return ", ".join(parts)


def cli_sigma(args: Any) -> int:
    """``kinsens sigma CHAIN [--scenario NAME | --active a,b,...] [--json]``."""
    import json

    from .chain import load_chain

    chain = load_chain(args.chain)
    scenario = getattr(args, "scenario", None)
    active_arg = getattr(args, "active", None)
    if active_arg is not None:
        active: Any = [a.strip() for a in active_arg.split(",") if a.strip()]
        if not active:
            from .errors import UsageError

            raise UsageError(f"--active needs stage names (known: {', '.join(chain.stage_names)})")
    else:
        active = scenario
    w = worst_case(chain, active)
    if getattr(args, "json", False):
        data = {
            "chain": chain.name,
            "scenario": scenario,
            "active": list(w.active),
            "sigma_r_mdeg": w.sigma_r * _RAD_TO_MDEG,
            "sigma_p_um": w.sigma_p * 1e6,
            "bound_r_mdeg": w.bound_r * _RAD_TO_MDEG,
            "bound_p_um": w.bound_p * 1e6,
            "certified": w.certified,
            "q_r": dict(w.q_r),
            "q_p": dict(w.q_p),
        }
        print(json.dumps(data, indent=2))
        return 0
    label = f"scenario {scenario}" if scenario else ("active " + ",".join(w.active))
    lines = [
        f"{chain.name}, {label}",
        f"  sigma_r = {w.sigma_r * _RAD_TO_MDEG:.6g} mdeg  (bound {w.bound_r * _RAD_TO_MDEG:.6g}, gap {w.r.gap:.1e}, searched: {', '.join(w.r.searched) or 'none'})",
        f"    at {_fmt_q(chain, w.q_r)}",
        f"  sigma_p = {w.sigma_p * 1e6:.6g} um    (bound {w.bound_p * 1e6:.6g}, gap {w.p.gap:.1e}, searched: {', '.join(w.p.searched) or 'none'})",
        f"    at {_fmt_q(chain, w.q_p)}",
        f"  {'certified' if w.certified else 'NOT certified'} (relative gap <= {RTOL:g}) in {w.seconds:.2f} s",
    ]
    print("\n".join(lines))
    return 0
