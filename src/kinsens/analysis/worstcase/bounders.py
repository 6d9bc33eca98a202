"""Interval bounders of the worst-case search: bounds of an index over batches of boxes.

Each bounder takes a :class:`~kinsens.analysis.worstcase.gram._Prep` and the
half-widths of the active columns and offers ``point_lower(C)`` (rigorous
enclosures of the objective at points) and ``boxes(lo, hi)`` (upper bounds
over boxes, lower bounds at their centres, and per-variable scores for
branching).  Everything is evaluated in outward-rounded interval arithmetic
(:mod:`kinsens.core.interval`), so the bounds hold including rounding; the
polygon bound, evaluated in floating point, adds a pad of 1e-12 of its terms'
magnitude, some 1e4 times the rounding error of its sums and products.
"""

from __future__ import annotations

import numpy as np

from kinsens.analysis.worstcase.config import DEFAULT_CONFIG
from kinsens.analysis.worstcase.gram import _Prep
from kinsens.core.interval import Interval, IntervalProgram
from kinsens.core.interval import round_down as _down
from kinsens.core.interval import round_up as _up

_U = 2.0**-53
#: Widest arc (rad) over which the polygon bound is formed (its tangent vertices lie at
#: ``1 / cos(w / (2 arcs))`` from the origin: 1.14 at this width; each sub-arc must stay below pi).
POLYGON_MAX_WIDTH = DEFAULT_CONFIG.polygon_max_width
#: Multiplications of the polygon bound's contractions per work unit, and its fixed cost per pair
#: (vertices, chunking).  Measured against the time of a unit of the interval bounds (4,096 pairs
#: per arm at 0.1 rad, 3 sub-arcs), a pair cost 30 units on Panda's sigma_r (counted 48), 98 on its
#: sigma_p (132), 8-23 on the 4-variable sigma_p of UR5, Stanford and Jaco (29), 5-6 on the small
#: ones (6-8): counted at or above its cost.
POLYGON_OPS_PER_UNIT = DEFAULT_CONFIG.polygon_ops_per_unit
POLYGON_PAIR_UNITS = DEFAULT_CONFIG.polygon_pair_units
#: Sub-arcs per angle of the polygon bound (each adds a tangent vertex: (2 + arcs)**k vertices).
#: Panda's sigma_p certifies after 30,965 boxes with 3, 92,797 with 2 (a third of the work, as
#: a pair costs 2.3x); with 1, Panda's sigma_r stays at a gap of 4e-4 after 16e6 work units.
POLYGON_ARCS = DEFAULT_CONFIG.polygon_arcs
#: Sub-arcs per angle from this many searched variables on: the 7-stage chain's sigma_p (6) took
#: 6.4e6 work units with 2, 8.5e6 with 3 (the vertices grow as (2 + arcs)**k).
POLYGON_FEWER_ARCS_FROM = DEFAULT_CONFIG.polygon_fewer_arcs_from


def _polygon_arcs(k: int) -> int:
    """Sub-arcs per angle of the polygon bound in *k* searched variables."""
    return POLYGON_ARCS if k < POLYGON_FEWER_ARCS_FROM else min(POLYGON_ARCS, 2)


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
        self._polygon_setup(prep, rho, coef)
        #: boxes() takes the sign-vector masks and the pruning threshold (second-order and polygon bounds)
        self.taylor = getattr(prep, "hess_program", None) is not None or self.polygon is not None
        #: work units spent beyond the per-evaluation unit (the second-order bound), read by the search
        self.extra_work = 0
        self._hess_ops = _ops(getattr(prep, "hess_program", None))
        #: work units of one box and of one point (a box's centre, a seed): the sign vectors combined
        #: plus an eighth of the interval operations their program runs (read by the search's counter)
        self.box_unit = self.ns + _ops(prep.box_program) // 8
        self.point_unit = self.ns + _ops(prep.point_program) // 8
        #: per float value at a point (:meth:`point_value`): measured 6-19x cheaper than the interval
        #: point on the suite's arms (40 and 400 points), counted at a quarter
        self.value_unit = self.point_unit // 4 + 1
        #: per sign vector, a proven bound of ``|F_s - F_s of the searched entries|`` (near identities,
        #: :meth:`set_slack`); None: the searched entries are the exact ones
        self.slack: np.ndarray | None = None

    def set_slack(self, pair_slack: np.ndarray) -> None:
        """Take per Gram pair a proven bound of ``|M_p - f_p|`` over the travels (the exact entry
        against the searched one, :func:`~kinsens.analysis.worstcase.gram.near_slack`): every
        upper bound of ``F_s`` then adds ``sum_p |coef_sp| slack_p`` and every lower one subtracts it."""
        s = np.asarray(pair_slack, dtype=float) @ self.ca
        # (sums of P products of non-negative doubles: within (P + 1) ulps; inf stays inf)
        self.slack = _up(s * (1.0 + (self.P + 2) * 2.0 * _U) + 1e-300)

    def _widen(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``[lo - slack, hi + slack]`` per sign vector (the last axis): enclosures of the exact F_s."""
        if self.slack is None:
            return lo, hi
        return _down(lo - self.slack), _up(hi + self.slack)

    def _combine(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Enclosure of ``coef @ w`` for ``w`` in ``[lo, hi]`` (..., P) -> (..., nS)."""
        mag = np.maximum(np.abs(lo), np.abs(hi))
        err = self.pad * (mag @ self.ca) + 1e-300
        up = hi @ self.cp + lo @ self.cn
        dn = lo @ self.cp + hi @ self.cn
        return _down(dn - err), _up(up + err)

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
        flo, fhi = self._widen(*self._combine(lo, hi))
        return flo.max(axis=1), fhi.max(axis=1)

    def point_value(self, C: np.ndarray) -> np.ndarray:
        """Float values of ``max_s F_s`` at points C (N, k) -> (N,), rounded to nearest (no enclosure).

        For comparisons only (a local search's moves): the point program run in
        plain float arithmetic, several times cheaper than its interval run.
        """
        n = C.shape[0]
        G = np.empty((n, self.P))
        for j, v in enumerate(self.prep.point_program.values(*[C[:, i] for i in range(self.k)])):
            G[:, j] = v
        return (G @ (self.cp + self.cn)).max(axis=1)

    def boxes(self, lo: np.ndarray, hi: np.ndarray, masks: np.ndarray | None = None,
              thresh: float = -np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bounds over boxes ``[lo, hi]`` (N, k).

        The second-order Taylor bound is computed only for the sign vectors
        flagged in *masks* (N, nS) whose first-order bound exceeds *thresh*.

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
        h = np.maximum(_up(hi - c), _up(c - lo))
        X = [Interval(lo[:, j], hi[:, j]) for j in range(self.k)]
        blocks = self._gram(self.prep.box_program, X, n)
        (glo, ghi) = blocks[0]
        _, fb_hi = self._widen(*self._combine(glo, ghi))
        # the centres by the point program (the Gram entries alone); the second-order bound's
        # gradients at the centres are evaluated below, for the boxes that need them
        Xc = [Interval.point(c[:, j]) for j in range(self.k)]
        ((clo, chi),) = self._gram(self.prep.point_program, Xc, n)
        # (with near identities the centre's F_s is widened by the slack, so the mean-value and
        # second-order forms built on fc_hi bound the exact F_s; their derivative terms bound the
        # searched entries' variation, which is all they need)
        fc_lo, fc_hi = self._widen(*self._combine(clo, chi))
        score = np.empty((n, self.ns, self.k))
        mono = np.zeros((n, self.ns, self.k), dtype=np.int8)
        for j in range(self.k):
            dlo, dhi = blocks[1 + j]
            d_lo, d_hi = self._combine(dlo, dhi)
            score[:, :, j] = np.maximum(np.abs(d_lo), np.abs(d_hi)) * h[:, j : j + 1]
            mono[:, :, j] = (d_lo > 0).astype(np.int8) - (d_hi < 0).astype(np.int8)
        #: per box, sign vector and variable: +1 (-1) where F_s is proven strictly increasing
        #: (decreasing) in the variable over the whole box, else 0 (the monotonicity test)
        self.last_mono = mono
        terms = score.sum(axis=2)
        mv = fc_hi + terms
        # rounding of the k products, the sums and the addition: relative to the magnitudes summed
        mv = _up(mv + (np.abs(fc_hi) + terms) * ((self.k + 2) * 2.0 * _U) + 1e-300)
        ub = np.minimum(fb_hi, mv)
        polygon = np.zeros(ub.shape, dtype=bool)
        if self.polygon is not None and self.k:
            need = ub > max(thresh, fc_lo.max())
            if masks is not None:
                need &= masks
            # (angles over arcs narrower than POLYGON_MAX_WIDTH: wider ones bulge too far)
            need &= ((hi - lo) <= POLYGON_MAX_WIDTH)[:, self.polygon_angles].all(axis=1)[:, None]
            bi, si = np.nonzero(need)
            if bi.size:
                poly = self._polygon(lo, hi, bi, si)
                if self.slack is not None:
                    poly = _up(poly + self.slack[si])
                ub[bi, si] = np.minimum(ub[bi, si], poly)
                self.extra_work += bi.size * self.pair_cost
                polygon = need
        if getattr(self.prep, "hess_program", None) is not None and self.k:
            # (where the polygon bound was formed, the second-order one is not: on the suite's arms
            # it was tighter on every box tried, 0.005 to 0.8 rad wide)
            need = (ub > max(thresh, fc_lo.max())) & ~polygon
            if masks is not None:
                need &= masks
            rows = np.flatnonzero(need.any(axis=1))
            if rows.size:
                # only the boxes that need it: their box rows, and their centres' derivatives
                Xs = [Interval(np.concatenate([x.lo[rows], y.lo[rows]]), np.concatenate([x.hi[rows], y.hi[rows]]))
                      for x, y in zip(X, Xc)]
                cb = self._gram(self.prep.box_program, [y[rows] for y in Xc], rows.size)
                bs = [(np.concatenate([blo[rows], clo_]), np.concatenate([bhi[rows], chi_]))
                      for (blo, bhi), (clo_, chi_) in zip(blocks, cb)]
                ub[rows] = np.minimum(ub[rows], self._taylor2(Xs, bs, fc_hi[rows], h[rows], rows.size, need[rows]))
                # work of the second-order bound: the centres' derivatives, its Hessian blocks and
                # the (box, sign vector) pairs bounded
                self.extra_work += rows.size * (self.box_unit + len(self.prep.hess_pairs) * self.ns // 4
                                                + self._hess_ops // 8) + int(need.sum()) * self.k
        return ub, fc_lo.max(axis=1), c, score

    def _polygon_setup(self, prep: _Prep, rho: np.ndarray, coef: np.ndarray) -> None:
        """Per sign vector, the multi-affine coefficients of the polygon bound (:meth:`_polygon`)."""
        T = getattr(prep, "polygon_tensor", None)
        self.polygon: np.ndarray | None = None
        #: work units of the polygon bound per (box, sign vector) it is formed for (read by the search
        #: to size its rounds)
        self.pair_cost = 0
        if T is None or not self.k:
            return
        k = self.k
        if prep.polygon_form == "gram":
            # F_s = sum_p coef_sp M_p: one multi-affine function per sign vector
            Ts = (coef @ T)[:, None, :]
        else:
            # v_s = sum_i s_i rho_i c_i: three multi-affine functions per sign vector, F_s = |v_s|^2
            m = len(prep.cols)
            Ts = np.einsum("si,i,icb->scb", self.signs, rho, T.reshape(m, 3, 3**k))
        self.polygon = Ts
        self._polygon_square = prep.polygon_form != "gram"
        #: per sign vector: sum over components of sum_b |T_b| (the rounding error's scale)
        self._polygon_mag = np.abs(Ts).sum(axis=(1, 2))
        self.polygon_angles = np.asarray(prep.polygon_angles, dtype=bool)
        # work units per (box, sign vector): the contractions' multiplications (3 nv**(j+1) 3**(k-j-1)
        # per component for the j-th vertex axis formed, in either order) over the cost of a unit
        nv = _polygon_arcs(k) + 2
        self.pair_cost = POLYGON_PAIR_UNITS + Ts.shape[1] * sum(3 * nv ** (j + 1) * 3 ** (k - j - 1) for j in range(k)) // POLYGON_OPS_PER_UNIT

    def _polygon(self, lo: np.ndarray, hi: np.ndarray, bi: np.ndarray, si: np.ndarray) -> np.ndarray:
        """The polygon bound of F_s over boxes ``bi`` for sign vectors ``si`` (pairs), (len(bi),).

        Each entry is multi-affine in the points ``(cos q, sin q)`` of the angles
        and in the displacements (:func:`~kinsens.analysis.worstcase.gram._multiaffine_tensor`),
        so over a product of convex polygons ``g_s(x) = sum_b T_b prod_j phi_j`` (the
        Gram form) and ``|v_s(x)|`` (the column form: the norm of a multi-affine
        vector, the maximum over unit vectors u of the multi-affine ``u . v_s``)
        attain their maxima at vertices.  The arc ``[lo, hi]`` of an angle, cut into
        :func:`_polygon_arcs` equal sub-arcs, lies in the polygon of its end points and
        the crossings of the sub-arcs' end tangents (at ``1 / cos(w / (2 arcs))`` from
        the origin); a displacement's interval is its own polygon.  The bound is the
        largest value over the ``(2 + arcs)**k`` vertex products, plus a rounding pad.
        Exact in the displacements, the bound's excess shrinks with the square of
        the arcs' widths, without the dependency losses of interval arithmetic.
        """
        k = self.k
        n = lo.shape[0]
        ang = self.polygon_angles
        nt = _polygon_arcs(k)
        nv = nt + 2
        V = np.empty((n, k, nv, 3))
        V[:, :, :, 0] = 1.0
        w = hi - lo
        r = 1.0 / np.cos(0.5 * w / nt)
        # angles: end points and the tangents' crossings of nt equal sub-arcs; displacements: the ends
        V[:, :, 0, 1] = np.where(ang, np.cos(lo), lo)
        V[:, :, 0, 2] = np.where(ang, np.sin(lo), 0.0)
        for t in range(nt):
            mid = lo + w * ((t + 0.5) / nt)
            V[:, :, 1 + t, 1] = np.where(ang, r * np.cos(mid), hi)
            V[:, :, 1 + t, 2] = np.where(ang, r * np.sin(mid), 0.0)
        V[:, :, nv - 1, 1] = np.where(ang, np.cos(hi), hi)
        V[:, :, nv - 1, 2] = np.where(ang, np.sin(hi), 0.0)
        comps = self.polygon.shape[1]
        f = np.empty(bi.size)
        # in chunks of pairs small enough for the cache (the last contraction holds comps * nv**k
        # values per pair; 1 MiB chunks ran 4x faster than 16 MiB ones on Panda's sigma_p)
        step = max(1, (1 << 17) // (comps * nv**k))
        for a in range(0, bi.size, step):
            b, sg = bi[a : a + step], si[a : a + step]
            X = self.polygon[sg]  # (m, comps, 3**k), variable 0's basis index the most significant
            m = X.shape[0]
            # the last variable first, its vertices trailing: (m, comps * 3**(k-1), nv)
            X = X.reshape(m, comps * 3 ** (k - 1), 3) @ np.swapaxes(V[b, k - 1], 1, 2)
            for j in range(k - 2, -1, -1):
                # variable j's basis (1, cos, sin) against its vertices, ahead of the vertices already
                # formed (long rows for the batched products): (m, comps * 3**j, nv, nv**(k-1-j))
                X = V[b, j][:, None] @ X.reshape(m, comps * 3**j, 3, nv ** (k - 1 - j))
            vals = X.reshape(m, comps, nv**k)
            f[a : a + step] = ((vals**2).sum(axis=1) if self._polygon_square else vals[:, 0]).max(axis=1)
        # rounding: every value is a sum of terms |T_b| prod |phi| <= mag * scale with
        # scale = prod_j max(1, |phi_j|); the products, sums and vertices err by far less than 1e-12 of it
        scale = np.prod(np.where(ang, np.maximum(r, 1.0), np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))), axis=1)[bi]
        mag = self._polygon_mag[si] * scale
        pad = 1e-12 * (mag**2 if self._polygon_square else mag) + 1e-300
        out = _up(f + pad)
        return np.where(np.isfinite(out), out, np.inf)

    def _taylor2(self, X: list[Interval], both: list[tuple[np.ndarray, np.ndarray]], fc_hi: np.ndarray,
                 h: np.ndarray, n: int, need: np.ndarray) -> np.ndarray:
        """Second-order Taylor bound of every F_s over the boxes, (n, nS).

        ``F(c + d) = F(c) + g(c).d + d^T H(xi) d / 2`` with ``xi`` in the box.  With
        ``Hm`` the midpoint of the enclosure of ``H`` over the box (any fixed
        symmetric matrix would do; the midpoint makes the remainder smallest) and ``Hm = V diag(lam) V^T + E``
        (a floating eigendecomposition and its residual, both bounded), ``y = V^T d``
        lies in ``|y_i| <= r_i = sum_k |V_ki| h_k``, and the quadratic separates:
        ``max g.d + d^T Hm d / 2 <= sum_i phi(gamma_i, lam_i, r_i) + sum |e_k| h_k +
        sum |E_jl| h_j h_l / 2`` with ``gamma = V^T g``, ``e = g - V gamma``.  The rest,
        ``d^T (H(xi) - Hm) d / 2``, is bounded by the enclosures of H over the box.
        The gap of this bound shrinks with the cube of the box size near a maximum
        (the mean-value form's with the square), flat directions included.
        """
        k = self.k
        # only the (box, sign vector) pairs that need the bound are gathered (never an (n, nS, k, k) array)
        bi, si = np.nonzero(need)
        m = bi.size
        # gradients at the centres: rows n.. of the derivative blocks
        g_lo = np.empty((m, k))
        g_hi = np.empty((m, k))
        for j in range(k):
            dlo, dhi = both[1 + j]
            a, b = self._combine(dlo[n:], dhi[n:])
            g_lo[:, j], g_hi[:, j] = a[bi, si], b[bi, si]
        HB_lo = np.empty((m, k, k))
        HB_hi = np.empty((m, k, k))
        # the Hessian over the boxes only: its midpoint is the expansion's quadratic term
        hblocks = self._gram(self.prep.hess_program, [Interval(x.lo[:n], x.hi[:n]) for x in X], n)
        for (j, l), (blo, bhi) in zip(self.prep.hess_pairs, hblocks):
            a, b = self._combine(blo, bhi)
            b_lo, b_hi = a[bi, si], b[bi, si]
            for jj, ll in ((j, l), (l, j)):
                HB_lo[:, jj, ll], HB_hi[:, jj, ll] = b_lo, b_hi
        f0, hs = fc_hi[bi, si], h[bi]
        Hm = 0.5 * (HB_lo + HB_hi)
        Hm = 0.5 * (Hm + np.swapaxes(Hm, -1, -2))
        gm = 0.5 * (g_lo + g_hi)
        g_rad = np.maximum(g_hi - gm, gm - g_lo)
        D = np.maximum(np.abs(HB_lo - Hm), np.abs(HB_hi - Hm))
        hh = hs[:, :, None] * hs[:, None, :]  # (N, k, k)
        with np.errstate(invalid="ignore", over="ignore"):
            lam, V = np.linalg.eigh(np.nan_to_num(Hm, nan=0.0, posinf=0.0, neginf=0.0))
            gamma = np.einsum("nji,nj->ni", V, gm)
            e = gm - np.einsum("nij,nj->ni", V, gamma)
            E = Hm - np.einsum("nij,nj,nlj->nil", V, lam, V)
            r = np.einsum("nki,nk->ni", np.abs(V), hs) * (1 + 1e-12)
            inside = (lam < 0) & (np.abs(gamma) <= -lam * r)
            phi = np.where(inside, gamma**2 / (2.0 * np.maximum(-lam, 1e-300)), np.abs(gamma) * r + 0.5 * lam * r**2)
            terms = [
                phi.sum(axis=1),
                (np.abs(e) * hs).sum(axis=1),
                0.5 * (np.abs(E) * hh).sum(axis=(1, 2)),
                (g_rad * hs).sum(axis=1),
                0.5 * (D * hh).sum(axis=(1, 2)),
            ]
            total = f0 + sum(terms)
            mag = np.abs(f0) + sum(np.abs(t) for t in terms) + (np.abs(gamma) * r).sum(axis=1) + (np.abs(lam) * r**2).sum(axis=1)
            total = total + mag * 1e-10 + 1e-300
            # the same expansion in the variables' own axes (tighter where the gradient dominates, as
            # the eigenvector rotation mixes the box's half-widths): per variable, the maximum of
            # g_k d_k + max(H_kk) d_k^2 / 2 over |d_k| <= h_k, plus the cross terms' magnitudes
            a = np.diagonal(HB_hi, axis1=1, axis2=2)
            inside = (a < 0) & (np.abs(gm) <= -a * hs)
            psi = np.where(inside, gm**2 / (2.0 * np.maximum(-a, 1e-300)), np.abs(gm) * hs + 0.5 * a * hs**2)
            cross = np.maximum(np.abs(HB_lo), np.abs(HB_hi)) * hh
            cross = 0.5 * (cross.sum(axis=(1, 2)) - np.trace(cross, axis1=1, axis2=2))
            axes = [psi.sum(axis=1), (g_rad * hs).sum(axis=1), cross]
            mag2 = np.abs(f0) + sum(np.abs(t) for t in axes) + (np.abs(gm) * hs).sum(axis=1) + (np.abs(a) * hs**2).sum(axis=1)
            alt = f0 + sum(axes) + mag2 * 1e-10 + 1e-300
            total = np.fmin(total, np.where(np.isfinite(alt), alt, np.inf))
        out = np.full(need.shape, np.inf)
        out[bi, si] = np.where(np.isfinite(total), total, np.inf)
        return out


def _ops(program: IntervalProgram | None) -> int:
    """Interval operations a compiled program runs per row (0 for none)."""
    return program.size if program is not None else 0


class _NumericGramBounder(_GramBounder):
    """As :class:`_GramBounder`, with ``M = G^T G`` and ``dM/dq`` formed from interval columns."""

    def __init__(self, prep: _Prep, rho: np.ndarray, pvals: list[Interval]):
        super().__init__(prep, rho, pvals)
        self.m = len(prep.cols)
        self.I = np.array([i for i, _ in prep.pairs])
        self.J = np.array([j for _, j in prep.pairs])
        self.diag = self.I == self.J
        #: work units per evaluation: the sign vectors plus the interval products forming M and dM/dq
        self.unit = self.ns + self.P * (self.k + 1) // 2
        self.box_unit = self.unit + _ops(prep.box_program) // 8
        self.point_unit = self.ns + self.P // 2 + _ops(prep.point_program) // 8
        self.value_unit = self.point_unit

    def point_value(self, C: np.ndarray) -> np.ndarray:
        """Midpoints of the enclosures of ``max_s F_s`` at points C (the point program gives columns)."""
        lo, hi = self.point_lower(C)
        return 0.5 * (lo + hi)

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
        #: work units per evaluation: the columns handled, three times over (the zonotope method at
        #: the centre costs about that against the interval operations; measured on the reference machine)
        self.unit = 3 * self.m
        #: work units spent beyond the per-evaluation unit (the second-order bound), read by the search
        self.extra_work = 0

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
        rad = _up(np.maximum(hi - mid, mid - lo))
        val = _exact_sigma(mid, self.rho)
        slack = (np.sqrt((rad**2).sum(axis=1)) * self.rho[None, :]).sum(axis=1)
        return val * (1 - 1e-12) - slack, val * (1 + 1e-12) + slack

    def point_lower(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._sigma_centre(C)

    def boxes(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = lo.shape[0]
        c = np.minimum(np.maximum(0.5 * (lo + hi), lo), hi)
        h = np.maximum(_up(hi - c), _up(c - lo))
        Xb = [Interval(lo[:, j], hi[:, j]) for j in range(self.k)]
        blocks = self._J(self.prep.box_program, Xb, n, 1 + self.k)
        # triangle inequality over the box: sum_i rho_i max |J_i[B]| (interval enclosure of each norm)
        jlo, jhi = blocks[0]
        mag = np.maximum(np.abs(jlo), np.abs(jhi))  # (n, 3, m)
        tri = (np.sqrt((mag**2).sum(axis=1)) * self.rho[None, :]).sum(axis=1) * (1 + 1e-14)
        per = np.zeros((n, self.k, 3, self.m))
        for j in range(self.k):
            dlo, dhi = blocks[1 + j]
            per[:, j] = np.maximum(np.abs(dlo), np.abs(dhi)) * h[:, j, None, None]
        dev = per.sum(axis=1)  # (n, 3, m) bound of |J(q) - J(c)| entrywise
        e = np.sqrt((dev**2).sum(axis=1)) * (1 + 1e-14)  # (n, m)
        s_lo, s_hi = self._sigma_centre(c)
        ub = np.minimum(s_hi + (e * self.rho[None, :]).sum(axis=1) * (1 + 1e-14), tri)
        second = self._second_order(c, h, hi > lo, Xb)
        if second is not None:
            ub = np.minimum(ub, second)
        # score: contribution of each variable
        score = (np.sqrt((per**2).sum(axis=2)) * self.rho[None, None, :]).sum(axis=2)
        return ub[:, None], s_lo, c, score[:, None, :]

    def _second_order(self, c: np.ndarray, h: np.ndarray, wide: np.ndarray, Xb: list[Interval]) -> np.ndarray | None:
        """Second-order bound of sigma over the boxes, or None where it does not apply.

        With ``L(q) = J(c) + sum_j dJ/dq_j(c) (q_j - c_j)`` the linearized
        columns and ``R = J - L`` the remainder (Taylor, interval Hessians over
        the box: ``|R_i| <= 1/2 sum_jl |d2J_i/dq_j dq_l [B]| h_j h_l``
        entrywise), ``sigma(q) <= sigma_L(q) + sum_i rho_i |R_i|``.  ``sigma_L``
        is convex in ``q`` (a norm of columns affine in ``q``, maximized over
        the sign vectors), so its maximum over the box is at one of the 2**k
        corners, where it is computed exactly.  The bound's excess shrinks
        quadratically with the box, where the first-order one's shrinks linearly.
        *wide* flags the variables each box leaves open (``hi > lo``); the
        bound applies when they are among those of the Hessian program.
        """
        program = self.prep.column_hess_program
        if program is None:
            return None
        pairs = self.prep.column_hess_pairs
        dims = sorted({j for pair in pairs for j in pair})
        open_dims = np.flatnonzero(wide.any(axis=0))
        if not set(open_dims.tolist()) <= set(dims):
            return None
        n = c.shape[0]
        k = len(dims)
        # values and first derivatives at the centres (enclosures: midpoints, radii into the remainder)
        Xc = [Interval.point(c[:, j]) for j in range(self.k)]
        blocks = self._J(self.prep.box_program, Xc, n, 1 + self.k)
        mids = [0.5 * (lo + hi) for lo, hi in blocks]
        rad = np.zeros_like(mids[0])
        for j, (lo, hi) in enumerate(blocks):
            r = _up(np.maximum(hi - mids[j], mids[j] - lo))
            rad += r if j == 0 else r * h[:, j - 1, None, None]
        # the remainder over the boxes
        hess = self._J(program, Xb, n, len(pairs))
        for (j, l), (lo, hi) in zip(pairs, hess):
            mag = np.maximum(np.abs(lo), np.abs(hi))
            rad += (0.5 if j == l else 1.0) * mag * (h[:, j] * h[:, l])[:, None, None]
        rem = (np.sqrt((rad**2).sum(axis=1)) * self.rho[None, :]).sum(axis=1) * (1 + 1e-12)
        # sigma of the linearized columns at every corner of every box
        corners = ((np.arange(1 << k)[:, None] >> np.arange(k)[None, :]) & 1) * 2.0 - 1.0  # (2^k, k)
        L = np.repeat(mids[0][:, None], 1 << k, axis=1)  # (n, 2^k, 3, m)
        for a, j in enumerate(dims):
            L += mids[1 + j][:, None] * (corners[:, a][None, :] * h[:, j][:, None])[:, :, None, None]
        corner = _exact_sigma(L.reshape(n << k, 3, self.m), self.rho).reshape(n, 1 << k).max(axis=1)
        # the corners cost a centre evaluation each, the Hessians one per pair
        self.extra_work += int(n * ((1 << k) + len(pairs)) * self.unit)
        return corner * (1 + 1e-12) + rem


def _exact_sigma(J: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """``max ||J rho||`` over the box, J (N, 3, m) -> (N,), by :func:`kinsens.analysis.sensitivity.sigma_from_jacobian`."""
    from kinsens.analysis.sensitivity import sigma_from_jacobian

    n, _, m = J.shape
    J6 = np.zeros((n, 6, m))
    J6[:, 3:, :] = J
    return np.asarray(sigma_from_jacobian(J6, rho))[:, 0]


