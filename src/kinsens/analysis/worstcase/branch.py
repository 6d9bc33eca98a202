"""The branch and bound over a box of travels, and the lower-bound searches that feed it.

:func:`branch_and_bound` maximizes a :class:`~kinsens.analysis.worstcase.bounders.Bounder`'s
objective over a box: best-first, a fixed amount of work per round (never a
timing, so equal inputs and budgets visit the same boxes in the same order on
any machine), sign vectors and boxes dropped once their bound is within the
tolerance of the incumbent or proven monotone towards a neighbour.  Its
incumbent comes from seeds (a grid and a lattice of travel ends and 45-degree
multiples), a multi-start pattern search and a multi-scale compass search
(:func:`incumbent`), all counted in work units (:class:`Counter`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from kinsens.analysis.worstcase.bounders import Bounder, PointObjective
from kinsens.analysis.worstcase.config import SearchConfig
from kinsens.model.chain import Chain

__all__ = [
    "Counter",
    "BBResult",
    "branch_and_bound",
    "compass",
    "end_dims",
    "incumbent",
    "lattice",
    "local_search",
    "seed_grid",
    "travel_box",
    "travel_ends",
]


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
