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
:mod:`kinsens.core.interval`, so the bound is rigorous including rounding).  The
mean-value form's gap shrinks quadratically with the box size, so the
relative gap reaches 1e-6 after about ten levels of subdivision.  Each round
splits the best boxes in four along the variable contributing most to the
mean-value term.  Sign vectors whose bound falls within the tolerance of the
incumbent are dropped for the box and all its children (their largest bound
is kept for the final bound); boxes with no sign vector left are discarded.
Lower bounds: the rigorous lower end of ``F(c)`` at every box centre, a seed
grid, and a bounded multi-scale compass search from the best point.  The
reported value is always ``sigma`` computed at the returned configuration
(:func:`kinsens.analysis.sensitivity.sigma`).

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

from kinsens.analysis.worstcase.bounders import (
    _FirstOrderBounder,
    _GramBounder,
    _NumericGramBounder,
)
from kinsens.analysis.worstcase.gram import MAX_ENUMERATED, _prepare, _reduce_range
from kinsens.core.interval import Interval
from kinsens.model.chain import Chain

__all__ = ["WorstCase", "IndexMax", "worst_case", "prepare", "maximize_index", "maximize_prepared", "MAX_ENUMERATED", "RTOL"]

#: A zero maximum counts as certified when its bound is at most this (SI: metres or radians),
#: far below any physical error; outward rounding of F = sigma^2 leaves bounds of ~1e-150.
ZERO_BOUND = 1e-30
#: Relative gap ``(bound - value) / value`` at which a maximum counts as certified.
RTOL = 1e-6

_WAYS = 4
#: Box-times-sign-vector evaluations per branch-and-bound round.
_ROUND_WORK = 1 << 17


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
        :func:`kinsens.analysis.sensitivity.sigma` at :attr:`q_r` / :attr:`q_p`.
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
    """(sigma_r, sigma_p) at one configuration by :func:`kinsens.analysis.sensitivity.sigma`."""
    from kinsens.analysis.sensitivity import sigma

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
        Compute the value with :func:`kinsens.analysis.sensitivity.sigma` at the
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

    def value_at(q: np.ndarray) -> float:
        sr, sp = _sigma_values(chain, q, names)
        return sr if which == "r" else sp

    return maximize_prepared(
        chain, prep, rho_all, value_at if evaluate else None, time_budget=time_budget, ranges=ranges, rtol=rtol, t0=t0
    )


def maximize_prepared(
    chain: Chain,
    prep: Any,
    half_widths: np.ndarray,
    value_at: Any = None,
    *,
    time_budget: float = 5.0,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    rtol: float = RTOL,
    t0: float | None = None,
) -> IndexMax:
    """Certified maximum over the workspace of ``max ||sum_k e_k c_k(q)||``, ``|e_k| <= h_k``.

    The columns ``c_k`` are those given to
    :func:`kinsens.analysis.worstcase.gram.prepare_columns` (or the Jacobian
    block of :func:`maximize_index`).

    Parameters
    ----------
    chain : Chain
        Its travels define the box.
    prep : _Prep
        From :func:`~kinsens.analysis.worstcase.gram.prepare_columns`.
    half_widths : ndarray, shape (m,)
        Half-width of every candidate column, SI (0 for inactive ones).
    value_at : callable, optional
        ``q (n,) -> value`` computing the index exactly at the returned
        configuration (else the rigorous lower bound there).
    time_budget, ranges, rtol
        As for :func:`maximize_index`.

    Returns
    -------
    IndexMax
    """
    t0 = time.perf_counter() if t0 is None else t0
    rho_all = np.asarray(half_widths, dtype=float)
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
            lower, bound, _finished, boxes = float(lo_[0]), float(hi_[0]), True, 1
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
            lower, bound, _finished, boxes = res.lower, res.bound, res.finished, res.boxes
    if sq:
        lower_s = math.sqrt(max(lower, 0.0))
        bound_s = float(np.nextafter(math.sqrt(max(bound, 0.0)), np.inf)) if bound > 0 else 0.0
    else:
        lower_s, bound_s = max(lower, 0.0), max(bound, 0.0)
    if value_at is not None:
        value = float(value_at(q))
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
