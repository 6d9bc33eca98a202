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
the others are set at the middle of their travel.  Variables ``M`` holds only
as a sum or a difference (parallel or antiparallel axes) are searched as one.
``M`` and its derivatives are compiled in nested harmonic form (sums of
``cos(h q)``, ``sin(h q)`` times nested coefficients), where each variable
occurs in few places, for tighter enclosures.

Branch and bound over the box of searched variables, with, per sub-box ``B``
(centre ``c``, half-widths ``h``) and sign vector ``s``, the upper bound

    F_s(B) <= min( F_s[B],  F_s(c) + sum_k |dF_s/dq_k [B]| h_k )

(interval enclosure and centred mean-value form; ``dM/dq`` is derived
symbolically, everything is evaluated in outward-rounded interval arithmetic,
:mod:`kinsens.core.interval`, so the bound is rigorous including rounding).  The
mean-value form's gap shrinks quadratically with the box size, so the
relative gap reaches 1e-6 after about ten levels of subdivision.  Two
refinements tighten it where it stays above the incumbent: the polygon bound
(the entries are multi-affine in each angle's ``(cos q, sin q)`` and in each
displacement, so the maximum over polygons around the arcs lies at their
vertices; :class:`~kinsens.analysis.worstcase.polygon.PolygonBound`)
and, where that is not formed, a second-order Taylor form.  Each round
splits the best boxes in four along the variable contributing most to the
mean-value term.  Sign vectors whose bound falls within the tolerance of the
incumbent are dropped for the box and all its children (their largest bound
is kept for the final bound); so are sign vectors whose ``F_s`` is proven
strictly monotone in a variable over a box whose rising face lies inside the
domain (the monotonicity test: the maximum lies across that face); boxes with
no sign vector left are discarded.
Lower bounds: the rigorous lower end of ``F(c)`` at every box centre, a seed
grid, and a bounded multi-scale compass search from the best point.  The
reported value is always ``sigma`` computed at the returned configuration
(:func:`kinsens.analysis.sensitivity.sigma`).

Large column expressions (general revolute chains) are not expanded: ``M``
and ``dM/dq`` are then formed in interval arithmetic from the columns and
their derivatives (``"gram-numeric"``; the first revolute stage's variable is
dropped when no active column lies below it, by rotational invariance).
With more than :attr:`SearchConfig.max_enumerated` active columns the sign vectors are not
enumerated; the bound is then first order, ``sigma(B) <= sigma(c) +
sum_i rho_i ||J_i[B] - J_i(c)||`` with ``sigma(c)`` exact (zonotope method),
capped per box by the triangle inequality and over the whole box by
``sum_i rho_i b_i`` (``b_i`` a proven bound of ``max |J_i|``), which converges
more slowly, and by the grouped triangle inequality: the sum of the maxima
of consecutive groups of columns, each group searched as a short chain of
its own (:func:`~kinsens.analysis.worstcase.floors.group_floor`; an enumerated search of more columns than a
group that stops at its budget gets it too, from a twentieth of the budget
kept aside).  With three or more searched variables a
second-order Taylor form with interval Hessians tightens the Gram bound
(cubic convergence near maxima, flat ridges included), the smaller of its
eigenvector form and its form in the variables' own axes.

The search is budgeted in work units (box and point evaluations times the
sign vectors, plus the interval operations), so its result depends on the
inputs and the budget only; a wall-clock cap is a separate safety net.  In
every case the search returns a valid bound and the gap, with ``stopped_by``
saying what ended an uncertified search; ``certified`` is true only if the
gap closed to :data:`RTOL` (:attr:`SearchConfig.rtol`).  Every step that can take long looks at the cap:
the derivation (:func:`kinsens.model.symbolic.derive`) and the Gram
preparation are given up past it (the bound is then the columns' reach, the
value the index at mid-travel), a kernel still to generate is generated by a
child process stopped at it (:func:`kinsens.codegen.kernels.load_within`;
without it the Jacobian comes from the stages, :mod:`kinsens.model.numeric`),
points are evaluated in blocks, and the grouped bound stops before groups it
could not finish.

Every cap, tolerance and work-accounting constant is a field of a
:class:`~kinsens.analysis.worstcase.config.SearchConfig`, passed down from the
entry points here (``config=None``: the defaults).  The preparation is
:mod:`.gram`'s (its types :mod:`.prep`), the bounders :mod:`.bounders`'.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from kinsens.analysis.worstcase.bounders import Bounder, PointObjective, make_bounder
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG, SearchConfig
from kinsens.analysis.worstcase.gram import MAX_ENUMERATED, prepare_index
from kinsens.analysis.worstcase.prep import FirstOrderPrep, NumericGramPrep, Prep, SymbolicGramPrep, ZeroPrep
from kinsens.analysis.worstcase.reach import column_norm_prep, column_reach, reach_from
from kinsens.analysis.worstcase.structure import reduce_range, rigid_stages
from kinsens.core.errors import KinsensError
from kinsens.model.chain import Chain
from kinsens.model.transforms import IDENTITY4

__all__ = [
    "WorstCase",
    "IndexMax",
    "SearchConfig",
    "worst_case",
    "prepare",
    "maximize_index",
    "maximize_prepared",
    "sigma_values",
    "split_sum",
    "MAX_ENUMERATED",
    "RTOL",
    "ZERO_BOUND",
    "DEFAULT_WORK",
    "DEFAULT_TIME_LIMIT",
]

#: Relative gap ``(bound - value) / value`` at which a maximum counts as certified (the default;
#: :attr:`SearchConfig.rtol`).
RTOL = DEFAULT_CONFIG.rtol
#: A zero maximum counts as certified when its bound is at most this (SI: metres or radians),
#: far below any physical error; outward rounding of F = sigma^2 leaves bounds of ~1e-150 (the
#: default; :attr:`SearchConfig.zero_bound`).
ZERO_BOUND = DEFAULT_CONFIG.zero_bound
#: Default work budget of :func:`worst_case` (both indices): box and point evaluations times
#: the sign vectors enumerated; about 10 s on the reference machine (2 cores) when nothing certifies.
DEFAULT_WORK = 32_000_000
#: Default wall-clock safety cap of :func:`worst_case`, seconds (the work budget normally ends first).
DEFAULT_TIME_LIMIT: float | None = 120.0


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
        ``(bound - value) / value <= rtol`` of the search's configuration (0 with a bound
        at most its ``zero_bound`` counts as certified).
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
        from large column expressions), ``"first-order"`` (many columns) or
        ``"triangle"`` (no closed form: the value from a local search on the
        composed kernels, the bound the smaller of the triangle inequality of
        the columns' reach and the grouped triangle inequality,
        :func:`~kinsens.analysis.worstcase.floors.group_floor`).
    seconds : float
        Wall time.
    work : int
        Work units spent (evaluations times sign vectors), the budget's unit.
    stopped_by : {"work", "time"} or None
        What ended an uncertified search: the work budget, the wall-clock cap;
        None when the search converged.
    columns : tuple of str
        Stages whose columns are active and non-zero.
    at_travel_ends : tuple of str
        Searched variables the index is proven convex in (every active column
        affine in them: linear stages), searched at the ends of their travels only.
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
    work: int = 0
    stopped_by: str | None = None
    columns: tuple[str, ...] = ()
    at_travel_ends: tuple[str, ...] = ()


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
        Both relative gaps ``(bound - value) / value`` are at most the configuration's ``rtol``.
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

    @property
    def work(self) -> int:
        """Work units spent by both searches."""
        return self.r.work + self.p.work

    @property
    def stopped_by(self) -> str | None:
        """``"time"`` if the wall-clock cap cut either search, else ``"work"`` if the budget did, else None."""
        reasons = {self.r.stopped_by, self.p.stopped_by}
        return "time" if "time" in reasons else "work" if "work" in reasons else None


# ---------------------------------------------------------------------------
# branch and bound


def travel_box(chain: Chain, ranges: Mapping[str, tuple[float, float]] | None) -> np.ndarray:
    """The box of travels (n, 2), SI, with *ranges* replacing some (what-if studies)."""
    box = np.asarray(chain.ranges, dtype=float)
    for var, (lo, hi) in (ranges or {}).items():
        i = chain.variables.index(var)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"bad range for {var}: {(lo, hi)}")
        box[i] = (lo, hi)
    return box



class Counter:
    """Work spent (box or point evaluations times sign vectors): the deterministic budget unit.

    Parameters
    ----------
    objective : PointObjective
        Its work units per box, point and float value are counted.
    budget : float
        Work units the search may spend.
    deadline : float
        ``time.perf_counter()`` of the wall-clock safety cap.
    """

    def __init__(self, objective: PointObjective, budget: float, deadline: float):
        # per evaluation: the sign vectors combined plus the interval operations run (an eighth)
        # (the second-order bound's Hessians are counted where they are evaluated)
        self.unit = max(int(objective.box_unit), 1)
        #: per point (a box's centre, a seed, a step of a local search): the objective's point program
        #: where it counts it apart (the Gram entries without their derivatives), else a box's unit
        self.point_unit = max(int(objective.point_unit), 1)
        #: per float value at a point (a local search's comparisons)
        self.value_unit = max(int(objective.value_unit), 1)
        self.work = 0
        self.budget = budget
        self.deadline = deadline
        self.timed_out = False

    def add(self, boxes: int) -> None:
        """Count *boxes* box evaluations."""
        self.work += boxes * self.unit

    def add_points(self, points: int) -> None:
        """Count *points* rigorous point evaluations."""
        self.work += points * self.point_unit

    def add_values(self, points: int) -> None:
        """Count *points* float values at points."""
        self.work += points * self.value_unit

    def out_of_time(self) -> bool:
        """Whether the deadline has passed (once it has, always)."""
        if time.perf_counter() > self.deadline:
            self.timed_out = True
        return self.timed_out


def lattice(lo: np.ndarray, hi: np.ndarray, revolute: np.ndarray, total: int = 4096) -> np.ndarray:
    """Configurations where maxima usually sit: travel ends, mid-travel and multiples of 45 degrees.

    The full product of the per-variable values when it has at most *total*
    points, else a reproducible sample of it (seeded: the same points on every run).
    """
    k = lo.size
    axes = []
    for j in range(k):
        vals = {float(lo[j]), float(hi[j]), float(0.5 * (lo[j] + hi[j]))}
        if revolute[j]:
            first = math.ceil(lo[j] / (0.25 * math.pi) - 1e-12)
            last = math.floor(hi[j] / (0.25 * math.pi) + 1e-12)
            if last - first < 64:
                vals |= {min(max(0.25 * math.pi * t, float(lo[j])), float(hi[j])) for t in range(first, last + 1)}
        axes.append(np.array(sorted(vals)))
    count = 1
    for a in axes:
        count *= a.size
    if count <= total:
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
    rng = np.random.default_rng(1)
    return np.stack([a[rng.integers(0, a.size, total)] for a in axes], axis=-1)


def seed_grid(lo: np.ndarray, hi: np.ndarray, total: int = 512) -> np.ndarray:
    """Seed points for the incumbent: a grid (few variables) or reproducible pseudo-random points."""
    k = lo.size
    if 3**k > total:
        rng = np.random.default_rng(0)
        pts = lo + rng.random((total, k)) * (hi - lo)
        return np.vstack([0.5 * (lo + hi), pts])
    g = max(3, int(total ** (1.0 / k)))
    axes = [np.linspace(lo[j], hi[j], g) for j in range(k)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)


def _point_values(objective: PointObjective, C: np.ndarray, counter: Counter) -> np.ndarray:
    """Values of the objective at points C (N, k) for comparisons (:meth:`PointObjective.point_value`), counted."""
    counter.add_values(C.shape[0])
    return objective.point_value(C)


def local_search(bounder: PointObjective, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, counter: Counter,
                  iterations: int = 120, share: float = math.inf) -> tuple[np.ndarray, float]:
    """Bounded multi-start pattern search for local maxima from the rows of *x0* (deterministic).

    Each iteration evaluates, in one batch for all starts, steps of each start's
    current size along every coordinate direction, its opposite and a fixed set
    of oblique directions (maxima of a maximum over sign vectors often sit on
    ridges that coordinate steps cannot climb); a start moves to its best point
    and doubles its step, or halves it when nothing improves, down to 1e-10 of
    the travel.  Stops after *iterations* or when *share* work units are spent.
    The moves compare float values (:func:`_point_values`); the returned value
    is the rigorous lower end of the objective at the best final point.
    """
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    S, k = x0.shape
    scale = np.maximum(hi - lo, 1e-300)
    rng = np.random.default_rng(2)
    oblique = rng.standard_normal((2 * k, k))
    oblique /= np.linalg.norm(oblique, axis=1, keepdims=True)
    dirs = np.vstack([np.eye(k), -np.eye(k), oblique, -oblique]) * scale[None, :]
    D = dirs.shape[0]
    x = np.minimum(np.maximum(x0, lo), hi)
    fx = _point_values(bounder, x, counter)
    step = np.full(S, 0.125)
    start = counter.work
    for _ in range(iterations):
        live = step >= 1e-10
        if not live.any() or counter.work - start >= share or counter.out_of_time():
            break
        rows = np.flatnonzero(live)
        cand = np.clip(x[rows, None, :] + step[rows, None, None] * dirs[None, :, :], lo, hi).reshape(-1, k)
        vals = _point_values(bounder, cand, counter).reshape(rows.size, D)
        j = np.argmax(vals, axis=1)
        best = vals[np.arange(rows.size), j]
        up = best > fx[rows]
        for a, (r, jj, b, u) in enumerate(zip(rows, j, best, up)):
            if u:
                x[r] = cand[a * D + jj]
                fx[r] = b
                step[r] = min(2.0 * step[r], 0.5)
            else:
                step[r] *= 0.5
    flo, _ = bounder.point_lower(x)
    counter.add_points(S)
    i = int(np.argmax(flo))
    return x[i], float(flo[i])


def compass(bounder: PointObjective, x: np.ndarray, f: float, lo: np.ndarray, hi: np.ndarray, counter: Counter,
             rounds: int = 15, share: float = math.inf) -> tuple[np.ndarray, float]:
    """Multi-scale compass search from *x* (rigorous lower value *f*): each round tries steps of
    2**-j (j = 0..44) of the travel along every coordinate direction and its opposite in one batch,
    and moves to the best point (float comparisons).  Returns the end point and its rigorous lower
    value if that exceeds *f*, else ``(x, f)``."""
    k = lo.size
    steps = 2.0 ** -np.arange(45)
    dirs = np.vstack([np.eye(k), -np.eye(k)]) * (hi - lo)[None, :]
    offsets = (steps[:, None, None] * dirs[None, :, :]).reshape(-1, k)
    start = counter.work
    x0 = x
    fx = float(_point_values(bounder, x[None, :], counter)[0])
    for _ in range(rounds):
        if counter.out_of_time() or counter.work - start + offsets.shape[0] * counter.value_unit > share:
            break
        cand = np.clip(x[None, :] + offsets, lo, hi)
        vals = _point_values(bounder, cand, counter)
        j = int(np.argmax(vals))
        if not vals[j] > fx:
            break
        x, fx = cand[j], float(vals[j])
    if x is x0:
        return x0, f
    flo, _ = bounder.point_lower(x[None, :])
    counter.add_points(1)
    return (x, float(flo[0])) if flo[0] > f else (x0, f)


@dataclass
class BBResult:
    """The outcome of :func:`branch_and_bound`.

    Attributes
    ----------
    q : ndarray, shape (k,)
        The incumbent (searched variables, SI).
    lower : float
        Its rigorous lower value of the objective.
    bound : float
        Proven upper bound of the objective over the box.
    boxes : int
        Boxes evaluated.
    finished : bool
        The queue emptied (the search converged).
    work : int
        The counter's work after the search.
    stopped_by : {"work", "time"} or None
        What ended an unfinished search.
    """

    q: np.ndarray
    lower: float
    bound: float
    boxes: int
    finished: bool
    work: int = 0
    stopped_by: str | None = None


def incumbent(bounder: PointObjective, lo0: np.ndarray, hi0: np.ndarray, revolute: np.ndarray, counter: Counter,
               starts: int = 10, ends: np.ndarray | None = None,
               shares: tuple[float, float, float] = (0.1, 0.2, 0.1), max_seeds: int = 4608) -> tuple[float, np.ndarray]:
    """Best lower bound from seed points (grid, lattice of travel ends and 45-degree multiples) and
    multi-start local search from the best distinct seeds.

    Variables flagged in *ends* (the index is convex in them) take seed values
    at the ends of their intervals only, and do not count towards the
    dimension that calls for a local search.  *shares* are the parts of the
    budget left for the seeds, the local search and the final compass search
    (the rest is the branch and bound's).
    """
    # seed points take at most a tenth of the budget
    left = max(counter.budget - counter.work, 0.0)
    room = int(max(64, min(max_seeds, shares[0] * left / counter.point_unit)))
    seeds = np.vstack([seed_grid(lo0, hi0, total=max(room // 9, 27)), lattice(lo0, hi0, revolute, total=room - room // 9)])
    dims = lo0.size
    if ends is not None and ends.any():
        upper = seeds[:, ends] >= 0.5 * (lo0[ends] + hi0[ends])
        seeds[:, ends] = np.where(upper, hi0[ends], lo0[ends])
        seeds = np.unique(seeds, axis=0)
        dims -= int(ends.sum())
    if counter.out_of_time():
        seeds = seeds[:1]  # past the deadline (thousands of seeds of a long chain take a second)
    s_lo, s_hi = bounder.point_lower(seeds)
    counter.add_points(seeds.shape[0])
    order = np.argsort(-(0.5 * (s_lo + s_hi)), kind="stable")
    inc, inc_q = float(s_lo[order[0]]), seeds[order[0]].copy()
    if dims <= 2:
        starts = 1  # the seed grid is dense in one or two variables; the branch and bound does the rest
    chosen: list[np.ndarray] = []
    for i in order:
        if len(chosen) >= starts:
            break
        x = seeds[i]
        if all(np.max(np.abs(x - c) / np.maximum(hi0 - lo0, 1e-300)) > 0.05 for c in chosen):
            chosen.append(x)
    if dims > 2:  # (in one or two variables the multi-scale compass below suffices)
        x, f = local_search(bounder, np.array(chosen), lo0, hi0, counter, share=shares[1] * left)
        if f > inc:
            inc, inc_q = f, x
    x, f = compass(bounder, inc_q, inc, lo0, hi0, counter, share=shares[2] * left)
    if f > inc:
        inc, inc_q = f, x
    return inc, inc_q


def end_dims(lo0: np.ndarray, hi0: np.ndarray, convex: np.ndarray | None, config: SearchConfig) -> np.ndarray:
    """Flags of the (at most :attr:`~SearchConfig.max_convex_ends`) convex variables put at the ends of
    their intervals (further ones are split like the others)."""
    ends = np.zeros(lo0.size, dtype=bool)
    if convex is not None:
        ends[[k for k in np.flatnonzero(convex) if hi0[k] > lo0[k]][: config.max_convex_ends]] = True
    return ends


def travel_ends(lo0: np.ndarray, hi0: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The root boxes: every combination of the ends of the intervals flagged in *ends* (others whole).

    The index is convex in each such variable (:func:`end_dims`), so its
    maximum over the box is its maximum over these faces: the search loses
    those dimensions.
    """
    dims = np.flatnonzero(ends)
    count = 1 << len(dims)
    lo = np.repeat(lo0[None, :], count, axis=0)
    hi = np.repeat(hi0[None, :], count, axis=0)
    for bit, k in enumerate(dims):
        upper = (np.arange(count) >> bit) & 1 == 1
        lo[upper, k] = hi0[k]
        hi[~upper, k] = lo0[k]
    return lo, hi


def branch_and_bound(bounder: Bounder, lo0: np.ndarray, hi0: np.ndarray, counter: Counter, rtol: float,
                     config: SearchConfig, revolute: np.ndarray | None = None, convex: np.ndarray | None = None,
                     ceiling: float = math.inf) -> BBResult:
    """Maximize the bounder's objective over the box ``[lo0, hi0]`` (vectorized best-first).

    The queue holds boxes with, per box, the sign vectors still alive and the
    largest upper bound among them.  Each round bisects the best boxes
    (along the variable contributing most to the mean-value term), bounds the
    children, raises the incumbent with their centres, and drops sign vectors
    (and boxes) whose bound is within ``rtol`` of the incumbent; the largest
    dropped bound is kept (``settled``) so the final bound covers everything.
    The search stops when the queue is empty (converged), when the work
    counter reaches its budget (``"work"``: deterministic), or at the
    wall-clock deadline (``"time"``, a safety cap).  A proven *ceiling* of the
    objective (from elsewhere) ends the search once the incumbent is within
    ``rtol`` of it; the caller's bound is then the ceiling.
    """
    k = lo0.size
    if revolute is None:
        revolute = np.zeros(k, dtype=bool)
    start_work = counter.work
    ends = end_dims(lo0, hi0, convex, config)
    inc, inc_q = incumbent(bounder, lo0, hi0, revolute, counter, ends=ends)
    settled = -np.inf
    Qlo, Qhi = travel_ends(lo0, hi0, ends)
    Qmask = np.ones((Qlo.shape[0], bounder.ns), dtype=bool)
    Qub = np.full(Qlo.shape[0], np.inf)
    Qdim = np.zeros(Qlo.shape[0], dtype=int)
    boxes = 0
    ways = config.split_ways
    # boxes split per round: a fixed amount of work (boxes x sign vectors), never a timing, so the
    # search visits the same boxes in the same order on any machine and under any load
    batch = int(min(1024, max(8, config.round_work // (ways * max(bounder.ns, 1)))))
    stopped_by: str | None = None
    first = True
    extra_per_box = 0.0
    alive_per_box = float(bounder.ns)
    while Qub.size:
        if inc * (1.0 + rtol) >= ceiling:
            break
        if not first:
            if counter.work >= counter.budget or Qub.size * max(bounder.ns, 8) > 40_000_000:
                stopped_by = "work"
                break
            if counter.out_of_time():
                stopped_by = "time"
                break
        if first:
            lo, hi, masks = Qlo, Qhi, Qmask
            Qlo, Qhi = np.empty((0, k)), np.empty((0, k))
            Qmask, Qub, Qdim = np.empty((0, bounder.ns), dtype=bool), np.empty(0), np.empty(0, dtype=int)
            first = False
        else:
            # never more than the budget left (at least one box): a bounded overshoot; a box costs its
            # evaluations plus what the last round's boxes spent beyond them (the polygon and
            # second-order bounds)
            per_box = counter.unit + counter.point_unit + max(extra_per_box, bounder.pair_cost * alive_per_box)
            take = int(min(batch, max(1, (counter.budget - counter.work) // (ways * per_box))))
            if Qub.size > take:
                # deterministic for equal inputs (no timing enters the queue)
                sel = np.argpartition(-Qub, take)[:take]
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
        ub, c_lo, cen, score = bounder.boxes(lo, hi, masks, inc * (1.0 + rtol))
        boxes += lo.shape[0]
        # each box and its centre
        counter.add(lo.shape[0])
        counter.add_points(lo.shape[0])
        extra = bounder.extra_work
        counter.work += extra
        extra_per_box = extra / max(lo.shape[0], 1)
        bounder.extra_work = 0
        j = int(np.argmax(c_lo))
        if c_lo[j] > inc:
            inc, inc_q = float(c_lo[j]), cen[j].copy()
        thresh = inc * (1.0 + rtol)
        mono = bounder.last_mono
        if mono is not None and k:
            # monotonicity test: where F_s is strictly monotone in a variable over a box whose face in
            # the rising direction is inside the domain, every point of the box is below a point of
            # the neighbouring box across that face, so the box cannot hold F_s's maximum: s is
            # dropped there without its bound (the boxes covering the face keep theirs)
            inner = ((mono > 0) & (hi < hi0)[:, None, :]) | ((mono < 0) & (lo > lo0)[:, None, :])
            masks = masks & ~inner.any(axis=2)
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
            alive_per_box = float(kp.sum()) / kp.shape[0]
            Qub = np.concatenate([Qub, u])
            Qdim = np.concatenate([Qdim, dim])
        # re-prune the queue against the (possibly raised) incumbent
        low = Qub <= thresh
        if low.any():
            settled = max(settled, float(Qub[low].max()))
            Qlo, Qhi, Qmask, Qub, Qdim = Qlo[~low], Qhi[~low], Qmask[~low], Qub[~low], Qdim[~low]
    rest_ub = float(Qub.max()) if Qub.size else -np.inf
    if not counter.timed_out:
        # polish the incumbent (a bounded amount of work, past the budget at most by this)
        if k - int(ends.sum()) > 2:
            x, f = local_search(bounder, inc_q, lo0, hi0, counter, share=0.05 * (counter.budget - start_work))
            if f > inc:
                inc, inc_q = f, x
        x, f = compass(bounder, inc_q, inc, lo0, hi0, counter, rounds=5, share=0.05 * (counter.budget - start_work))
        if f > inc:
            inc, inc_q = f, x
    bound = max(inc, settled, rest_ub)
    return BBResult(inc_q, inc, bound, boxes, stopped_by is None, counter.work, stopped_by)


# ---------------------------------------------------------------------------
# public API


def sigma_values(chain: Chain, q: np.ndarray, active: tuple[str, ...]) -> tuple[float, float]:
    """(sigma_r, sigma_p) at one configuration by :func:`kinsens.analysis.sensitivity.sigma`."""
    from kinsens.analysis.sensitivity import sigma

    sr, sp = sigma(chain, q, active=active)
    return float(sr), float(sp)


def _check_limits(budget: float | None, time_budget: float | None) -> tuple[float, float]:
    work = DEFAULT_WORK / 2 if budget is None else budget
    cap = math.inf if time_budget is None else time_budget
    if isinstance(work, bool) or not isinstance(work, (int, float)) or not (work >= 0 and math.isfinite(work)):
        raise ValueError(f"budget must be a finite number >= 0 of work units, got {budget!r}")
    if isinstance(cap, bool) or not isinstance(cap, (int, float)) or math.isnan(cap) or cap < 0:
        raise ValueError(f"time_budget must be a number of seconds >= 0 or None, got {time_budget!r}")
    return float(work), float(cap)


def maximize_index(
    chain: Chain,
    which: str,
    active: str | Iterable[str] | None = None,
    *,
    budget: float | None = None,
    time_budget: float | None = DEFAULT_TIME_LIMIT,
    evaluate: bool = True,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    rtol: float | None = None,
    config: SearchConfig | None = None,
) -> IndexMax:
    """Certified maximum of one index over the workspace.

    Parameters
    ----------
    chain : Chain
    which : {"r", "p"}
        ``"r"``: sigma_r from J_w (rad); ``"p"``: sigma_p from J_v (m).
    active : None, scenario name or stage names
    budget : float, optional
        Work units for the search (evaluations of a box or point times the
        sign vectors enumerated; default half of :data:`DEFAULT_WORK`).  The
        result depends on the inputs and this budget only, not on timing.
    time_budget : float or None, default DEFAULT_TIME_LIMIT
        Wall-clock safety cap in seconds (symbolic preparation included;
        None: no cap).  When it stops the search the result says
        ``stopped_by="time"``.
    evaluate : bool, default True
        Compute the value with :func:`kinsens.analysis.sensitivity.sigma` at the
        returned configuration (else the rigorous lower bound from the Gram
        evaluation at that configuration, which agrees to rounding).
    ranges : mapping variable -> (lo, hi), optional
        Travels (SI) replacing the chain's for some variables (what-if studies).
    rtol : float, optional
        Relative gap at which the search stops (default the configuration's
        :attr:`~SearchConfig.rtol`, :data:`RTOL`; ``certified`` is still judged
        against the configuration's).
    config : SearchConfig, optional
        Caps, tolerances and work accounting (default
        :data:`~kinsens.analysis.worstcase.config.DEFAULT_CONFIG`).

    Returns
    -------
    IndexMax
    """
    config = DEFAULT_CONFIG if config is None else config
    if which not in ("r", "p"):
        raise ValueError("which must be 'r' or 'p'")
    work_budget, cap = _check_limits(budget, time_budget)
    t0 = time.perf_counter()
    names = chain.resolve_active(active)
    rho_all = np.asarray(chain.rho(names), dtype=float)
    moving = tuple(bool(r > 0) for r in rho_all)
    from kinsens.model.symbolic import OutOfTime, derive

    deadline = t0 + cap
    try:
        closed = derive(chain, simplify=False, deadline=deadline if math.isfinite(deadline) else None).is_closed
    except OutOfTime:
        # the closed form was not built in time: the bound that needs none (its steps look at the clock)
        return maximize_composed(chain, which, names, rho_all, work_budget, cap, ranges, t0, maximize_index, config,
                                 cut=True)
    if not closed:
        return maximize_composed(chain, which, names, rho_all, work_budget, cap, ranges, t0, maximize_index, config)
    if time.perf_counter() > deadline:
        # no time left for the symbolic preparation (seconds for a long chain)
        return maximize_composed(chain, which, names, rho_all, work_budget, cap, ranges, t0, maximize_index, config,
                                 cut=True)
    # the symbolic steps are capped by size; past 60 % of the time cap the rest goes numeric, past
    # the cap the preparation is given up
    try:
        prep = prepare_index(chain, which, moving, deadline=t0 + 0.6 * cap, stop=deadline, config=config)
    except OutOfTime:
        return maximize_composed(chain, which, names, rho_all, work_budget, cap, ranges, t0, maximize_index, config,
                                 cut=True)

    def value_at(q: np.ndarray) -> float:
        from kinsens.codegen import kernels

        # the kernel, unless it has to be generated and that would end past the search's time
        # (a closed-form kernel of 16 stages takes seconds): then the Jacobian from the stages
        if kernels.load_within(chain, max(deadline, time.perf_counter())) is None:
            from kinsens.analysis.sensitivity import sigma_from_jacobian
            from kinsens.model.numeric import jacobian_at

            sr, sp = (float(v) for v in sigma_from_jacobian(jacobian_at(chain, q), rho_all))
        else:
            sr, sp = sigma_values(chain, q, names)
        return sr if which == "r" else sp

    return maximize_prepared(
        chain, prep, rho_all, value_at if evaluate else None,
        budget=work_budget, time_budget=cap, ranges=ranges, rtol=rtol, t0=t0, config=config,
    )


def maximize_prepared(
    chain: Chain,
    prep: Prep,
    half_widths: np.ndarray,
    value_at: Callable[[np.ndarray], float] | None = None,
    *,
    budget: float | None = None,
    time_budget: float | None = DEFAULT_TIME_LIMIT,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    rtol: float | None = None,
    t0: float | None = None,
    config: SearchConfig | None = None,
) -> IndexMax:
    """Certified maximum over the workspace of ``max ||sum_k e_k c_k(q)||``, ``|e_k| <= h_k``.

    The columns ``c_k`` are those of a preparation: the Jacobian block's
    (:func:`maximize_index`) or any others given to
    :func:`kinsens.analysis.worstcase.gram.prepare_columns` (the error budget's).

    Parameters
    ----------
    chain : Chain
        Its travels define the box.
    prep : Prep
        The preparation of the columns (:mod:`~kinsens.analysis.worstcase.prep`),
        made under the same *config* as this call's.
    half_widths : ndarray, shape (m,)
        Half-width of every candidate column, SI (0 for inactive ones).
    value_at : callable, optional
        ``q (n,) -> value`` computing the index exactly at the returned
        configuration (else the rigorous lower bound there).
    budget, time_budget, ranges, rtol, config
        As for :func:`maximize_index`.
    t0 : float, optional
        ``time.perf_counter()`` when the work began (the preparation's time counts).

    Returns
    -------
    IndexMax
    """
    config = DEFAULT_CONFIG if config is None else config
    rtol = config.rtol if rtol is None else rtol
    work_budget, cap = _check_limits(budget, time_budget)
    t0 = time.perf_counter() if t0 is None else t0
    deadline = t0 + cap
    rho_all = np.asarray(half_widths, dtype=float)
    # symbolic work past its deadline went to the numeric path: the result may then depend on timing
    prep_cut = time.perf_counter() > t0 + 0.6 * cap
    rho = rho_all[list(prep.cols)]
    box = travel_box(chain, ranges)
    q = 0.5 * (box[:, 0] + box[:, 1])
    boxes = 0
    work = 0
    stopped_by: str | None = None
    floor = math.inf
    floor_cut = False
    ends: tuple[str, ...] = ()
    if isinstance(prep, ZeroPrep):
        lower = bound = 0.0
        sq = False
    else:
        bounder = make_bounder(prep, rho, chain, box, config)
        sq = bounder.squared
        if not prep.searched:
            lo_, hi_ = bounder.point_lower(np.zeros((1, 0)))
            lower, bound, boxes, work = float(lo_[0]), float(hi_[0]), 1, bounder.ns
        else:
            idx = list(prep.searched_idx)
            lo0, hi0 = box[idx, 0].copy(), box[idx, 1].copy()
            # a variable standing for u + sum s_w w spans the range of that sum
            merged = dict(prep.merged) if isinstance(prep, SymbolicGramPrep) else {}
            for k, i in enumerate(idx):
                for w, sg in merged.get(i, ()):
                    lo0[k] += min(sg * box[w, 0], sg * box[w, 1])
                    hi0[k] += max(sg * box[w, 0], sg * box[w, 1])
            # symmetries of the Gram matrix shrink the box without changing the maximum
            symmetries = prep.symmetries if isinstance(prep, SymbolicGramPrep) else ()
            for k, (shift_pi, even) in enumerate(symmetries):
                lo0[k], hi0[k] = reduce_range(float(lo0[k]), float(hi0[k]), shift_pi, even)
            revolute = np.array([chain.stages[i].joint == "revolute" for i in idx])
            # stop tolerance on the objective: F = sigma^2 (gram) or sigma (first order)
            tol = 1.6 * rtol if sq else 0.8 * rtol
            # the search gets the rest of the cap, at least a fifth of it
            counter = Counter(bounder, work_budget, max(deadline, time.perf_counter() + 0.2 * cap))

            def grouped(share: float) -> None:
                # the grouped triangle inequality (groups of columns searched whole) lowers the floor
                nonlocal floor, floor_cut
                gf = group_floor(chain, prep.which, rho_all, list(prep.cols), ranges, share * work_budget,
                                 counter.deadline, maximize_index, config)
                counter.work += gf.work
                floor_cut = floor_cut or gf.timed_out
                floor = min(floor, gf.bound)

            if isinstance(prep, FirstOrderPrep):
                # the triangle inequality sum_i rho_i max |J_i| (each maximum certified) is a floor
                # the bound never exceeds; it gets a tenth of the budget
                floor = triangle_floor(prep, rho, box, chain, counter, 0.1 * work_budget, config)
                if len(prep.cols) > config.max_enumerated and not prep.column_stages:
                    grouped(0.3)  # before the search: a ceiling that can end it
            # the enumerated search of an index with more columns than a group gets a twentieth of the
            # budget less; should it not converge, the grouped triangle inequality gets that twentieth
            late_groups = (isinstance(prep, (SymbolicGramPrep, NumericGramPrep)) and not prep.column_stages
                           and len(prep.cols) > min(config.group_columns(prep.which)))
            if late_groups:
                counter.budget = 0.95 * work_budget
            convex = np.array(prep.convex, dtype=bool) if len(prep.convex) == len(idx) else None
            ends = tuple(prep.searched[k] for k in np.flatnonzero(end_dims(lo0, hi0, convex, config)))
            ceiling = floor if not sq or not math.isfinite(floor) else float(np.nextafter(floor * floor, np.inf))
            res = branch_and_bound(bounder, lo0, hi0, counter, tol, config, revolute, convex, ceiling)
            q[idx] = res.q
            for k, i in enumerate(idx):
                if i in merged:
                    q[[i, *(w for w, _ in merged[i])]] = split_sum(float(res.q[k]), [(i, 1), *merged[i]], box)
            if late_groups and res.stopped_by == "work":
                grouped(0.05)
            lower, bound, boxes, work, stopped_by = res.lower, res.bound, res.boxes, counter.work, res.stopped_by
    if sq:
        lower_s = math.sqrt(max(lower, 0.0))
        bound_s = float(np.nextafter(math.sqrt(max(bound, 0.0)), np.inf)) if bound > 0 else 0.0
    else:
        lower_s, bound_s = max(lower, 0.0), max(bound, 0.0)
    bound_s = min(bound_s, floor)
    if value_at is not None:
        value = float(value_at(q))
    else:
        value = lower_s
    bound_s = max(bound_s, value)
    if value > 0:
        gap = (bound_s - value) / value
    else:
        # a zero maximum: the bound is rounding dust (padding of ~1e-300 in F = sigma^2) or not
        gap = 0.0 if bound_s <= config.zero_bound else math.inf
    certified = gap <= config.rtol
    if certified:
        stopped_by = None
    elif prep_cut or floor_cut:
        stopped_by = "time"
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
        work=int(work),
        stopped_by=stopped_by,
        columns=tuple((prep.labels[i] if prep.labels else chain.stages[prep.stage_of(i)].name) for i in prep.cols),
        at_travel_ends=ends,
    )


def split_sum(t: float, terms: list[tuple[int, int]], box: np.ndarray) -> np.ndarray:
    """Values of the variables ``(i, s_i)`` of *terms*, each inside its travel, with ``sum s_i q_i = t``
    (clipped to the reachable range): every term starts at its smallest contribution and takes what
    is left of ``t`` in turn."""
    los = [min(sg * box[i, 0], sg * box[i, 1]) for i, sg in terms]
    rest = t - sum(los)
    out = np.empty(len(terms))
    for n, ((i, sg), low) in enumerate(zip(terms, los)):
        take = min(max(rest, 0.0), float(box[i, 1] - box[i, 0]))
        out[n] = sg * (low + take)
        rest -= take
    return out


# ---------------------------------------------------------------------------
# chains without a closed form


class KernelPoints:
    """Values of an index at points from the generated kernels (composed chains: no symbolic columns);
    a :class:`~kinsens.analysis.worstcase.bounders.PointObjective`.

    ``point_lower`` returns sigma computed by :func:`kinsens.analysis.sensitivity.sigma`
    with a relative margin of 1e-12 either side (its rounding); there are no box bounds.
    Without a *kernel* (none could be generated before the time limit) the Jacobian
    comes from :func:`kinsens.model.numeric.jacobian_at`.  Points are evaluated in
    blocks of about :attr:`~SearchConfig.kernel_chunk_work` work units (a point of a
    64-column index takes milliseconds); past *deadline* only the first point of a
    call is, the others get ``-inf`` (no value: below every evaluated point, never an
    incumbent), and :attr:`cut` is set.  A point costs
    :attr:`~SearchConfig.kernel_point_cost` work units per column.
    """

    def __init__(self, chain: Chain, which: str, names: tuple[str, ...], idx: list[int], q0: np.ndarray, m: int,
                 config: SearchConfig, kernel: Any = None, deadline: float = math.inf):
        self.chain, self.names, self.idx, self.q0 = chain, names, idx, q0
        self.col = 0 if which == "r" else 1
        self.ns = 1
        #: work units per point: the kernel evaluation of sigma costs about this many interval
        #: evaluations of a column per column (measured on the reference machine)
        self.unit = config.kernel_point_cost * max(m, 1)
        self.box_unit = max(self.unit, 1)
        self.point_unit = self.box_unit
        self.value_unit = self.point_unit
        self._kernel = kernel
        self._params = dict(chain.parameters)
        self._rho = np.asarray(chain.rho(names), dtype=float)
        #: the Jacobian rows of the other index, zeroed (its columns then drop out at once)
        self._other = slice(0, 3) if which == "r" else slice(3, 6)
        self.deadline = deadline
        self.cut = False
        self._chunk = max(1, config.kernel_chunk_work // self.unit) if kernel is not None else 1

    def _values(self, C: np.ndarray) -> np.ndarray:
        from kinsens.analysis.sensitivity import sigma_from_jacobian

        Q = np.repeat(self.q0[None, :], C.shape[0], axis=0)
        Q[:, self.idx] = C
        # the exact sigma of :func:`kinsens.analysis.sensitivity.sigma`, for this index alone
        if self._kernel is not None:
            J = np.array(self._kernel.jacobian(Q, self._params), dtype=float)
        else:
            from kinsens.model.numeric import jacobian_at

            J = jacobian_at(self.chain, Q)
        J[:, self._other, :] = 0.0
        return np.asarray(sigma_from_jacobian(J, self._rho)[:, self.col], dtype=float).reshape(-1)

    def point_lower(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sigma at points C (N, k) with a relative margin of 1e-12 either side, (N,), (N,)."""
        N = C.shape[0]
        v = np.full(N, -np.inf)
        start = 0
        while start < N:
            late = time.perf_counter() > self.deadline
            if late and start:
                self.cut = True
                break
            stop = min(N, start + (1 if late else self._chunk))
            v[start:stop] = self._values(C[start:stop])
            start = stop
        return v * (1 - 1e-12), v * (1 + 1e-12)

    def point_value(self, C: np.ndarray) -> np.ndarray:
        """Midpoints of :meth:`point_lower` at points C (N, k) -> (N,)."""
        flo, fhi = self.point_lower(C)
        return 0.5 * (flo + fhi)


class _Spent(Exception):
    """The local optimizer's share of the budget is used up."""


def gradient_polish(bounder: PointObjective, x0: np.ndarray, f0: float, lo: np.ndarray, hi: np.ndarray,
                    counter: Counter, share: float) -> tuple[float, np.ndarray]:
    """Bounded quasi-Newton ascent (L-BFGS-B) from *x0* with central-difference gradients (deterministic).

    Each gradient is one batch of ``2 k + 1`` points (steps of 1e-7 of each
    travel, inside the box); every point evaluated counts against *share* and
    the best one is kept, so the result is never below ``f0``.
    """
    if counter.out_of_time():
        return f0, x0
    from scipy.optimize import minimize

    k = x0.size
    step = 1e-7 * np.maximum(hi - lo, 1e-12)
    limit = counter.work + share
    best = [f0, np.asarray(x0, dtype=float).copy()]

    def fg(x: np.ndarray) -> tuple[float, np.ndarray]:
        if counter.work >= limit or counter.out_of_time():
            raise _Spent
        x = np.clip(x, lo, hi)
        up = np.minimum(x + step, hi)
        dn = np.maximum(x - step, lo)
        P = np.vstack([x[None, :], np.where(np.eye(k, dtype=bool), up[None, :], x[None, :]),
                       np.where(np.eye(k, dtype=bool), dn[None, :], x[None, :])])
        vals, _ = bounder.point_lower(P)
        counter.add(P.shape[0])
        j = int(np.argmax(vals))
        if vals[j] > best[0]:
            best[0], best[1] = float(vals[j]), P[j].copy()
        width = np.where(up > dn, up - dn, 1.0)
        grad = (vals[1 : k + 1] - vals[k + 1 :]) / width
        return -float(vals[0]), -grad

    try:
        minimize(fg, best[1], jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                 options={"maxiter": 500, "ftol": 1e-15, "gtol": 1e-14})
    except _Spent:
        pass
    return best[0], best[1]


def maximize_composed(chain: Chain, which: str, names: tuple[str, ...], rho_all: np.ndarray, work_budget: float,
                      cap: float, ranges: Mapping[str, tuple[float, float]] | None, t0: float,
                      maximize: Maximize, config: SearchConfig, cut: bool = False) -> IndexMax:
    """Maximum of one index of a chain with no closed form (composed kernels): method ``"triangle"``.

    The value comes from the seed lattice and the multi-start local search on
    the generated kernels; the bound is the smaller of the triangle inequality
    over the whole box, ``sum_i rho_i b_i`` with ``b_i`` the column's
    link-length reach (:func:`kinsens.analysis.worstcase.reach.column_reach`),
    proven from the link lengths alone, and the grouped triangle inequality
    (:func:`~kinsens.analysis.worstcase.floors.group_floor`: groups of stages
    small enough for closed forms, searched by *maximize*).
    No branch and bound refines it (there are no symbolic columns to bound
    over boxes), so the result is certified only when the value reaches that
    bound.

    Every step looks at the deadline ``t0 + cap``: the kernel is waited for
    until then (:func:`kinsens.codegen.kernels.load_within`; without it the
    values come from :func:`kinsens.model.numeric.jacobian_at`), the points
    are evaluated in blocks, the grouped bound is given up when its groups
    would not all be searched in time.  It is also what a chain whose closed
    form or preparation the deadline cut gets (*cut*): the same valid bound.
    """
    from kinsens.codegen import kernels

    box = travel_box(chain, ranges)
    q = 0.5 * (box[:, 0] + box[:, 1])
    active = [i for i in range(chain.n) if rho_all[i] > 0]
    if not active:
        return IndexMax(0.0, 0.0, {v: float(x) for v, x in zip(chain.variables, q)}, True, 0.0, (), (), 0, "zero",
                        time.perf_counter() - t0)
    # rigid-motion invariance: the stages at or below the lowest active one move the columns rigidly
    fixed = set(rigid_stages(chain, min(active)))
    idx = [i for i in range(chain.n) if i not in fixed]
    deadline = t0 + cap
    kernel = kernels.load_within(chain, deadline)
    bounder = KernelPoints(chain, which, names, idx, q, len(active), config, kernel, deadline)
    counter = Counter(bounder, work_budget, deadline)
    # no kernel in time, or no closed form in time: the value at mid-travel and the reach bound only
    short = cut or kernel is None
    searched = tuple(chain.variables[i] for i in idx)
    # the grouped triangle inequality (groups small enough for a closed form), three tenths of the budget
    cols = [i for i in active if which == "p" or chain.stages[i].joint == "revolute"]
    grouped = math.inf
    groups_cut = False
    if len(cols) > min(config.group_columns(which)) and not short:
        gf = group_floor(chain, which, rho_all, cols, ranges, 0.3 * work_budget, t0 + cap, maximize, config)
        counter.work += gf.work
        groups_cut = gf.timed_out
        grouped = gf.bound
    work = 0
    if idx and not short:
        lo0, hi0 = box[idx, 0].copy(), box[idx, 1].copy()
        revolute = np.array([chain.stages[i].joint == "revolute" for i in idx])
        # no branch and bound follows: the whole budget goes to the seeds and the local searches
        f, x = incumbent(bounder, lo0, hi0, revolute, counter, shares=(0.25, 0.25, 0.1), max_seeds=20_000)
        f, x = gradient_polish(bounder, x, f, lo0, hi0, counter, share=max(counter.budget - counter.work, 0.0))
        q[idx] = x
    counter.timed_out |= short or groups_cut or bounder.cut
    work = counter.work
    value = float(bounder.point_lower(q[idx][None, :] if idx else np.zeros((1, 0)))[0][0] / (1 - 1e-12))
    total = 0.0
    for i in active:
        total += float(rho_all[i]) * column_reach(chain, which, i)
    bound = max(min(float(np.nextafter(total * (1 + 4 * len(active) * 2.0**-53), np.inf)), grouped), value)
    gap = (bound - value) / value if value > 0 else (0.0 if bound <= config.zero_bound else math.inf)
    certified = gap <= config.rtol
    stopped_by = "time" if counter.timed_out and not certified else None
    return IndexMax(
        value=value,
        bound=bound,
        q={v: float(x) for v, x in zip(chain.variables, q)},
        certified=bool(certified),
        gap=float(gap),
        searched=searched,
        column_dependencies=searched,
        boxes=0,
        method="triangle",
        seconds=time.perf_counter() - t0,
        work=int(work),
        stopped_by=stopped_by,
        columns=tuple(chain.stages[i].name for i in active),
    )


# ---------------------------------------------------------------------------
# triangle-inequality ceilings


def triangle_floor(prep: FirstOrderPrep, rho: np.ndarray, box: np.ndarray, chain: Chain, counter: Counter,
                   share: float, config: SearchConfig) -> float:
    """Certified ``sum_i rho_i max_B |J_i|`` (the triangle inequality), each column maximized by branch and bound.

    A column's norm is invariant under the motion of the stages at or below
    it, so only the variables of the stages above it are searched
    (:func:`~kinsens.analysis.worstcase.reach.column_norm_prep`); each column
    gets its share of *share* work units from *counter*.
    """
    total = 0.0
    start = counter.work
    m = len(prep.cols)
    for c in range(m):
        if counter.out_of_time():
            # past the deadline a column keeps its reach alone (inf for the error budget's: no floor)
            f = math.inf
        else:
            cp = column_norm_prep(prep, chain, c, config)
            b = make_bounder(cp, np.array([rho[c]]), chain, box, config)
            if not cp.searched:
                _, hi = b.point_lower(np.zeros((1, 0)))
                f = float(hi[0])
            else:
                idx = list(cp.searched_idx)
                sub = Counter(b, start + share * (c + 1) / m, counter.deadline)
                sub.work = counter.work
                res = branch_and_bound(b, box[idx, 0].copy(), box[idx, 1].copy(), sub, 1e-8, config, None,
                                       np.array(cp.convex, dtype=bool))
                counter.work = sub.work
                counter.timed_out = sub.timed_out
                f = res.bound
        # the smaller of the column's own branch and bound and its link-length reach
        # the link-length reach bounds a Jacobian column; other columns (the error budget's) go without it
        reach = float(rho[c]) * (column_reach(chain, prep.which, prep.cols[c]) if not prep.column_stages else math.inf)
        total += min(float(np.nextafter(math.sqrt(max(f, 0.0)), np.inf)), float(np.nextafter(reach * (1 + 1e-12), np.inf)))
    return float(np.nextafter(total * (1.0 + 4 * m * 2.0**-53), np.inf))


def sub_chain(chain: Chain, a: int, b: int, tool: bool, rho_all: np.ndarray) -> Chain:
    """Stages ``a..b`` of *chain* as a chain of their own (base at stage ``a - 1``'s frame), with the
    half-widths *rho_all* (per stage of *chain*) as their repeatabilities.

    Its Jacobian columns are the chain's columns of those stages seen from
    frame ``a - 1`` (a rigid motion, which keeps every norm): with *tool* the
    chain's tool point (``b`` the last stage), else the origin of frame ``b``.
    """
    stages = tuple(replace(st, repeatability=float(rho_all[a + j])) for j, st in enumerate(chain.stages[a : b + 1]))
    return replace(
        chain, name=f"{chain.name}[{chain.stages[a].name}..{chain.stages[b].name}]", stages=stages,
        scenarios={}, base_transform=IDENTITY4, tool_transform=chain.tool_transform if tool else IDENTITY4,
        source=None,
    )


@dataclass(frozen=True)
class GroupFloor:
    """The grouped triangle inequality: a proven bound of one index and how it was made.

    Attributes
    ----------
    bound : float
        The bound (rad or m; inf when no grouped bound was made).
    work : int
        Work units the groups' searches spent.
    groups : tuple of (str, str, float, bool)
        Per group: first stage, last stage, the group's bound, whether its searches certified.
    timed_out : bool
        The wall-clock cap cut a group's search (its bound is valid, but depends on timing).
    """

    bound: float
    work: int
    groups: tuple[tuple[str, str, float, bool], ...]
    timed_out: bool = False


class Maximize(Protocol):
    """:func:`~kinsens.analysis.worstcase.maximize_index`'s signature, as the groups' searches call it."""

    def __call__(self, chain: Chain, which: str, active: tuple[str, ...], *, budget: float, time_budget: float,
                 evaluate: bool, ranges: Mapping[str, tuple[float, float]] | None,
                 config: SearchConfig) -> IndexMax: ...


def group_floor(chain: Chain, which: str, rho_all: np.ndarray, cols: list[int],
                ranges: Mapping[str, tuple[float, float]] | None, work_budget: float, deadline: float,
                maximize: Maximize, config: SearchConfig) -> GroupFloor:
    """``sum_g max_q max_s |sum_{i in g} s_i rho_i J_i|`` over consecutive groups g of the active columns.

    The index is ``max_s |sum_i s_i rho_i J_i|``; by the triangle inequality over
    the groups it is at most the sum of the groups' own maxima, each a chain of
    the columns of :meth:`SearchConfig.group_columns` (every size there is tried, the
    smallest sum kept) searched by *maximize* (the enumerated branch and bound of
    :func:`~kinsens.analysis.worstcase.maximize_index`, whose bound is valid where
    it does not certify too).  A group's sigma_r
    is that of its stages alone (J_w,i = z_i, seen from the group's base frame).
    Its sigma_p is exact for the last group (the stages from its first one to the
    tool); for another group ending at stage b, ``J_v,i = z_i x (o_b - o_i) + z_i x
    (p - o_b)`` gives ``B + R A``, with B the group's sigma_p at the origin of frame
    b, A its sigma_r and R the proven reach from that origin to the tool
    (:func:`kinsens.analysis.worstcase.reach.reach_from`).  Callers take the
    smaller of this and the columns' own triangle inequality.
    """
    sizes = [g for g in config.group_columns(which) if g < len(cols)] or [len(cols)]
    best = GroupFloor(math.inf, 0, ())
    work, cut = 0, False
    for size in sizes:
        f = group_partition(chain, which, rho_all, cols, size, ranges, work_budget / len(sizes), deadline, maximize,
                            config)
        work, cut = work + f.work, cut or f.timed_out
        if f.bound < best.bound:
            best = f
    return GroupFloor(best.bound, work, best.groups, cut)


def group_partition(chain: Chain, which: str, rho_all: np.ndarray, cols: list[int], size: int,
                    ranges: Mapping[str, tuple[float, float]] | None, work_budget: float,
                    deadline: float, maximize: Maximize, config: SearchConfig) -> GroupFloor:
    """The grouped triangle inequality (:func:`group_floor`) for groups of at most *size* columns."""
    parts = np.array_split(np.asarray(cols), math.ceil(len(cols) / size))
    searches = sum(1 if which == "r" or k == len(parts) - 1 else 2 for k in range(len(parts)))
    each = work_budget / max(searches, 1)
    total, work = 0.0, 0
    groups: list[tuple[str, str, float, bool]] = []
    cut: list[bool] = []

    def search(sub: Chain, w: str, active: tuple[str, ...]) -> IndexMax:
        keep = None if ranges is None else {v: r for v, r in ranges.items() if v in sub.variables}
        r = maximize(sub, w, active, budget=each, time_budget=max(deadline - time.perf_counter(), 0.0),
                     evaluate=False, ranges=keep, config=config)
        cut.append(r.stopped_by == "time")
        return r

    started = time.perf_counter()
    for k, g in enumerate(parts):
        # the bound needs every group: none is started past the deadline, nor when the groups so far,
        # at their mean time, say the rest would end past it (each group's derivation is one
        # uninterruptible step of up to a second or so)
        now = time.perf_counter()
        if now > deadline or (k and now + (now - started) / k * (len(parts) - k) > deadline):
            return GroupFloor(math.inf, int(work), tuple(groups), True)
        a, b = int(g[0]), int(g[-1])
        active = tuple(chain.stages[i].name for i in g)
        try:
            bound, work, ok = one_group(chain, which, rho_all, a, b, k == len(parts) - 1, active, search, work)
        except KinsensError:
            # a group the model refuses (too large a closed form, say): no grouped bound
            return GroupFloor(math.inf, int(work), tuple(groups), any(cut))
        groups.append((chain.stages[a].name, chain.stages[b].name, bound, ok))
        total += bound
    total = float(np.nextafter(total * (1.0 + 4 * len(parts) * 2.0**-53), np.inf))
    return GroupFloor(total if math.isfinite(total) else math.inf, int(work), tuple(groups), any(cut))


def one_group(chain: Chain, which: str, rho_all: np.ndarray, a: int, b: int, last: bool, active: tuple[str, ...],
              search: Callable[[Chain, str, tuple[str, ...]], IndexMax], work: int) -> tuple[float, int, bool]:
    """One group's bound (see :func:`group_floor`), the work so far plus its searches', and whether they certified."""
    if which == "r":
        r = search(sub_chain(chain, a, b, False, rho_all), "r", active)
        return r.bound, work + r.work, r.certified
    if last:
        r = search(sub_chain(chain, a, chain.n - 1, True, rho_all), "p", active)
        return r.bound, work + r.work, r.certified
    reach = reach_from(chain, b + 1)
    sub = sub_chain(chain, a, b, False, rho_all)
    rp, rr = search(sub, "p", active), search(sub, "r", active)
    bound = float(np.nextafter((rp.bound + reach * rr.bound) * (1 + 4 * 2.0**-53), np.inf))
    return bound, work + rp.work + rr.work, rp.certified and rr.certified


def prepare(chain: Chain, active: str | Iterable[str] | None = None, *, config: SearchConfig | None = None) -> None:
    """Do (and cache) the symbolic preparation of both indices of *chain* for *active*.

    :func:`worst_case` does it on first use; calling it ahead (for example
    before forking workers) moves the cost out of the timed or parallel part.
    The preparation is cached under *config* (default
    :data:`~kinsens.analysis.worstcase.config.DEFAULT_CONFIG`): pass the one the
    searches will use.
    """
    names = chain.resolve_active(active)
    moving = tuple(r > 0 for r in chain.rho(names))
    for which in ("r", "p"):
        prepare_index(chain, which, moving, config=config)


def _shared_steps(chain: Chain, deadline: float) -> None:
    """The steps both indices need, each until *deadline* at most: the derivation and, for a chain
    without a closed form, the columns' reach (the bound; half a second for 64 stages) and its kernel
    (generating a 64-stage one takes seconds)."""
    from kinsens.codegen import kernels
    from kinsens.model.symbolic import OutOfTime, derive

    try:
        model = derive(chain, simplify=False, deadline=deadline if math.isfinite(deadline) else None)
    except OutOfTime:
        model = None

    def reaches() -> None:
        for i in range(chain.n):
            for which in ("r", "p"):
                column_reach(chain, which, i)  # (cached)

    def meanwhile() -> None:
        # while a child generates the kernel: the reaches, and the Jacobian at mid-travel from the
        # stages (what the indices report if the kernel is not done in time; cached)
        from kinsens.model.numeric import jacobian_at

        reaches()
        jacobian_at(chain, [0.5 * (lo + hi) for lo, hi in chain.ranges])

    if model is None:
        reaches()
    elif not model.is_closed:
        kernels.load_within(chain, deadline, meanwhile)


def worst_case(
    chain: Chain,
    active: str | Iterable[str] | None = None,
    *,
    budget: float | None = None,
    time_budget: float | None = DEFAULT_TIME_LIMIT,
    config: SearchConfig | None = None,
) -> WorstCase:
    """Certified worst case of sigma_r and sigma_p over the workspace.

    Parameters
    ----------
    chain : Chain
        The chain; its stage travels (``range``) define the workspace box.
    active : None, str or iterable of str
        None (every stage), a scenario name, or stage names; locked stages
        contribute no error.
    budget : float, optional
        Work units for both searches (default :data:`DEFAULT_WORK`, about 10 s
        on a 2-core laptop for a chain that does not certify earlier): half
        for sigma_r, what it leaves for sigma_p.  Equal inputs and budget give
        equal results on any machine and under any load.
    time_budget : float or None, default DEFAULT_TIME_LIMIT
        Wall-clock safety cap in seconds for both: the steps they share
        first (the derivation; the kernel of a chain without a closed form),
        then half of what is left for sigma_r; returns within about
        ``1.2 * time_budget + 0.5`` s.  A result it cut short says
        ``stopped_by == "time"`` and still holds a proven bound.
    config : SearchConfig, optional
        Caps, tolerances and work accounting of both searches (default
        :data:`~kinsens.analysis.worstcase.config.DEFAULT_CONFIG`).

    Returns
    -------
    WorstCase
        Values (rad, m), in-range configurations attaining them, proven
        bounds over the whole box, and ``certified``.

    Raises
    ------
    UsageError
        For an unknown scenario or stage name.
    ValueError
        For a budget or time limit that is not a finite non-negative number.
    """
    work, cap = _check_limits(DEFAULT_WORK if budget is None else budget, time_budget)
    t0 = time.perf_counter()
    names = chain.resolve_active(active)
    _shared_steps(chain, t0 + cap)
    r = maximize_index(chain, "r", names, budget=0.5 * work, time_budget=0.5 * max(cap - (time.perf_counter() - t0), 0.0),
                       config=config)
    remaining = max(cap - (time.perf_counter() - t0), 0.05 * cap)
    p = maximize_index(chain, "p", names, budget=max(work - r.work, 0.5 * work), time_budget=remaining, config=config)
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
