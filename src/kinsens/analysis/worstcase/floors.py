"""Triangle-inequality ceilings: proven bounds of an index that need no enumeration.

* :func:`triangle_floor`: ``sum_i rho_i max |J_i|``, each column's maximum
  certified by its own branch and bound (or its link-length reach);
* :func:`group_floor`: the grouped triangle inequality, the sum of the maxima
  of consecutive groups of columns, each group searched as a short chain of
  its own (:func:`sub_chain`) by the enumerated search.

The search takes the smaller of these and its own bound; a chain without a
closed form gets the grouped bound only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from kinsens.analysis.worstcase.bounders import make_bounder
from kinsens.analysis.worstcase.branch import Counter, branch_and_bound
from kinsens.analysis.worstcase.config import SearchConfig
from kinsens.analysis.worstcase.prep import FirstOrderPrep
from kinsens.analysis.worstcase.reach import column_norm_prep, column_reach, reach_from
from kinsens.analysis.worstcase.results import IndexMax
from kinsens.core.errors import KinsensError
from kinsens.model.chain import Chain
from kinsens.model.transforms import IDENTITY4

__all__ = ["GroupFloor", "Maximize", "group_floor", "group_partition", "one_group", "sub_chain", "triangle_floor"]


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
