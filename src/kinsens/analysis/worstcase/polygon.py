"""The polygon bound: entries multi-affine in each angle's ``(cos q, sin q)``, maxima at vertices.

An entry of a D-H chain's columns is a product of transforms each holding one
joint's variable, so it is affine in ``(cos q, sin q)`` of every angle ``q``
and in every displacement separately; so are the Gram entries of sigma_r.
Over a product of convex polygons around the arcs of a box such a function
attains its maximum at a vertex, which gives a bound free of the dependency
losses of interval arithmetic (:class:`PolygonBound`).  The symbolic side
writes the entries in that form (:func:`polygon_form`, :func:`multiaffine_tensor`);
the numeric side evaluates the bound over batches of boxes.  The bound,
evaluated in floating point, adds a pad of 1e-12 of its terms' magnitude,
some 1e4 times the rounding error of its sums and products.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy

from kinsens.analysis.worstcase.config import SearchConfig
from kinsens.analysis.worstcase.exact import fixed_value
from kinsens.analysis.worstcase.trig import harmonics, poly
from kinsens.core.interval import round_up as _up
from kinsens.model.chain import Chain

__all__ = ["PolygonForm", "PolygonBound", "polygon_form", "multiaffine_tensor", "polygon_arcs"]


@dataclass(frozen=True)
class PolygonForm:
    """The multi-affine form of an index's entries over the searched variables.

    Attributes
    ----------
    form : {"gram", "columns"}
        ``"gram"``: the P Gram entries, one row per pair; ``"columns"``: the
        active columns' entries, 3 rows per column (``F_s = |v_s|^2``).
    tensor : ndarray, shape (rows, 3**k)
        The coefficients ``T`` of ``sum_b T_b prod_j phi_j[b_j]``, with
        ``phi_j = (1, cos q_j, sin q_j)`` for an angle and ``(1, d_j, 0)`` for a
        displacement; variable 0 the slowest index (units of the entries).
    angles : tuple of bool
        Per searched variable, whether it is an angle (else a displacement, m).
    """

    form: str
    tensor: np.ndarray = field(compare=False, repr=False)
    angles: tuple[bool, ...]


def polygon_form(gram: Sequence[sympy.Expr], entries: Sequence[sympy.Expr], searched: tuple[str, ...],
                 merged: Mapping[str, Sequence[tuple[str, int]]], chain: Chain, syms: Mapping[str, sympy.Symbol],
                 deadline: float, config: SearchConfig) -> PolygonForm | None:
    """The polygon bound's form: the Gram entries if they are multi-affine (sigma_r of D-H
    chains), else the columns' entries (sigma_p), else None.

    The columns are taken at the Gram matrix's configurations: the variables a
    merged one stands for at 0, the variables the Gram matrix does not hold at
    an exact value of their travel (any value gives the same Gram matrix).
    """
    k = len(searched)
    if not 0 < k <= config.max_polygon_vars or time.perf_counter() > deadline:
        return None
    angles = tuple(chain.stages[chain.variables.index(v)].joint == "revolute" for v in searched)
    tensor = multiaffine_tensor(gram, searched, angles, syms, deadline, config)
    if tensor is not None:
        return PolygonForm("gram", tensor, angles)
    held = {syms[w]: sympy.Integer(0) for ws in merged.values() for w, _ in ws}
    keep = {syms[v] for v in searched}
    for st in chain.stages:
        if st.symbol not in keep and st.symbol not in held:
            held[st.symbol] = fixed_value(*st.range)
    tensor = multiaffine_tensor([e.xreplace(held) for e in entries], searched, angles, syms, deadline, config)
    if tensor is not None:
        return PolygonForm("columns", tensor, angles)
    return None


def multiaffine_tensor(exprs: Sequence[sympy.Expr], searched: Sequence[str], angles: Sequence[bool],
                       syms: Mapping[str, sympy.Symbol], deadline: float, config: SearchConfig) -> np.ndarray | None:
    """*exprs* as multi-affine functions of the searched variables' harmonics, or None.

    An entry of a D-H chain's columns is a product of transforms each holding
    one joint's variable, so on the torus it is affine in ``(cos q, sin q)`` of
    every angle ``q`` (and in every displacement) separately; the Gram entries
    of sigma_r, ``z_i . z_j``, are too.  Each entry is written exactly as
    ``sum_b T_b prod_j phi_j[b_j]`` with ``phi_j = (1, cos q_j, sin q_j)`` for an
    angle and ``(1, d_j, 0)`` for a displacement (product-to-sum identities per
    monomial, :func:`~kinsens.analysis.worstcase.trig.harmonics`); an entry with a non-vanishing second harmonic,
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
    budget = config.max_polygon_terms
    mine = {syms[v] for v in searched}
    for row, e in enumerate(exprs):
        if time.perf_counter() > deadline:
            return None
        # sines and cosines of sums (a joint's offset, angles added) by the addition formulas; a
        # multiple of a variable (a geared stage: cos(300 q)) is a higher harmonic: no polygon form
        atoms = [a for a in e.atoms(sympy.sin, sympy.cos) if a.args[0].free_symbols & mine]
        for a in atoms:
            arg = a.args[0]
            if len(sympy.Add.make_args(arg)) > config.max_trig_sum or not arg.is_polynomial(*mine):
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


def polygon_arcs(k: int, config: SearchConfig) -> int:
    """Sub-arcs per angle of the polygon bound in *k* searched variables
    (:attr:`~SearchConfig.polygon_arcs`, at most 2 from :attr:`~SearchConfig.polygon_fewer_arcs_from` on)."""
    return config.polygon_arcs if k < config.polygon_fewer_arcs_from else min(config.polygon_arcs, 2)


class PolygonBound:
    """The polygon bound of every ``F_s`` (sign vector s) of an index, over batches of boxes.

    Parameters
    ----------
    form : PolygonForm
        The entries' multi-affine form (k searched variables, k >= 1).
    signs : ndarray, shape (nS, m)
        The sign vectors enumerated.
    rho : ndarray, shape (m,)
        Half-widths of the active columns, SI.
    coef : ndarray, shape (nS, P)
        ``F_s = sum_p coef_sp M_p``.
    config : SearchConfig
        Sub-arcs and work accounting.

    Attributes
    ----------
    tensor : ndarray, shape (nS, comps, 3**k)
        Per sign vector the multi-affine coefficients of ``F_s`` (1 component,
        Gram form) or of ``v_s = sum_i s_i rho_i c_i`` (3 components, column form).
    squared : bool
        Column form: the bound is ``max |v_s|^2`` over the vertices.
    magnitude : ndarray, shape (nS,)
        Per sign vector, ``sum |T_b|`` over components (the rounding error's scale).
    angles : ndarray of bool, shape (k,)
        Which searched variables are angles.
    max_width : float
        Widest arc (rad) of an angle for which the bound is formed.
    pair_cost : int
        Work units per (box, sign vector) pair bounded (read by the search to size its rounds).
    """

    def __init__(self, form: PolygonForm, signs: np.ndarray, rho: np.ndarray, coef: np.ndarray, config: SearchConfig):
        T = form.tensor
        k = self.k = len(form.angles)
        if form.form == "gram":
            # F_s = sum_p coef_sp M_p: one multi-affine function per sign vector
            Ts = (coef @ T)[:, None, :]
        else:
            # v_s = sum_i s_i rho_i c_i: three multi-affine functions per sign vector, F_s = |v_s|^2
            m = signs.shape[1]
            Ts = np.einsum("si,i,icb->scb", signs, rho, T.reshape(m, 3, 3**k))
        self.tensor = Ts
        self.squared = form.form != "gram"
        self.magnitude = np.abs(Ts).sum(axis=(1, 2))
        self.angles = np.asarray(form.angles, dtype=bool)
        self.max_width = config.polygon_max_width
        self.arcs = polygon_arcs(k, config)
        # work units per (box, sign vector): the contractions' multiplications (3 nv**(j+1) 3**(k-j-1)
        # per component for the j-th vertex axis formed, in either order) over the cost of a unit
        nv = self.arcs + 2
        self.pair_cost = (config.polygon_pair_units
                          + Ts.shape[1] * sum(3 * nv ** (j + 1) * 3 ** (k - j - 1) for j in range(k)) // config.polygon_ops_per_unit)

    def bound(self, lo: np.ndarray, hi: np.ndarray, bi: np.ndarray, si: np.ndarray) -> np.ndarray:
        """The polygon bound of F_s over boxes ``bi`` for sign vectors ``si`` (pairs), (len(bi),).

        Each entry is multi-affine in the points ``(cos q, sin q)`` of the angles
        and in the displacements (:func:`multiaffine_tensor`),
        so over a product of convex polygons ``g_s(x) = sum_b T_b prod_j phi_j`` (the
        Gram form) and ``|v_s(x)|`` (the column form: the norm of a multi-affine
        vector, the maximum over unit vectors u of the multi-affine ``u . v_s``)
        attain their maxima at vertices.  The arc ``[lo, hi]`` of an angle, cut into
        :func:`polygon_arcs` equal sub-arcs, lies in the polygon of its end points and
        the crossings of the sub-arcs' end tangents (at ``1 / cos(w / (2 arcs))`` from
        the origin); a displacement's interval is its own polygon.  The bound is the
        largest value over the ``(2 + arcs)**k`` vertex products, plus a rounding pad.
        Exact in the displacements, the bound's excess shrinks with the square of
        the arcs' widths, without the dependency losses of interval arithmetic.
        """
        k = self.k
        n = lo.shape[0]
        ang = self.angles
        nt = self.arcs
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
        comps = self.tensor.shape[1]
        f = np.empty(bi.size)
        # in chunks of pairs small enough for the cache (the last contraction holds comps * nv**k
        # values per pair; 1 MiB chunks ran 4x faster than 16 MiB ones on Panda's sigma_p)
        step = max(1, (1 << 17) // (comps * nv**k))
        for a in range(0, bi.size, step):
            b, sg = bi[a : a + step], si[a : a + step]
            X = self.tensor[sg]  # (m, comps, 3**k), variable 0's basis index the most significant
            m = X.shape[0]
            # the last variable first, its vertices trailing: (m, comps * 3**(k-1), nv)
            X = X.reshape(m, comps * 3 ** (k - 1), 3) @ np.swapaxes(V[b, k - 1], 1, 2)
            for j in range(k - 2, -1, -1):
                # variable j's basis (1, cos, sin) against its vertices, ahead of the vertices already
                # formed (long rows for the batched products): (m, comps * 3**j, nv, nv**(k-1-j))
                X = V[b, j][:, None] @ X.reshape(m, comps * 3**j, 3, nv ** (k - 1 - j))
            vals = X.reshape(m, comps, nv**k)
            f[a : a + step] = ((vals**2).sum(axis=1) if self.squared else vals[:, 0]).max(axis=1)
        # rounding: every value is a sum of terms |T_b| prod |phi| <= mag * scale with
        # scale = prod_j max(1, |phi_j|); the products, sums and vertices err by far less than 1e-12 of it
        scale = np.prod(np.where(ang, np.maximum(r, 1.0), np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))), axis=1)[bi]
        mag = self.magnitude[si] * scale
        pad = 1e-12 * (mag**2 if self.squared else mag) + 1e-300
        out = _up(f + pad)
        return np.where(np.isfinite(out), out, np.inf)
