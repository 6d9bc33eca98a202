"""Chains without a closed form (composed kernels): values from local searches, bounds from reach.

A chain whose closed-form kinematics exceed the size limit has no symbolic
columns to bound over boxes.  Its index is searched on the generated kernels
(:class:`KernelPoints`, or the stages' Jacobian when no kernel is ready in
time) by the seed lattice, the multi-start local search and a quasi-Newton
polish; its bound is the smaller of the columns' link-length reach and the
grouped triangle inequality (method ``"triangle"``, :func:`maximize_composed`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from kinsens.analysis.worstcase.bounders import PointObjective
from kinsens.analysis.worstcase.branch import Counter, incumbent, travel_box
from kinsens.analysis.worstcase.config import SearchConfig
from kinsens.analysis.worstcase.floors import Maximize, group_floor
from kinsens.analysis.worstcase.reach import column_reach
from kinsens.analysis.worstcase.results import IndexMax
from kinsens.analysis.worstcase.structure import rigid_stages
from kinsens.model.chain import Chain

__all__ = ["KernelPoints", "gradient_polish", "maximize_composed"]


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
