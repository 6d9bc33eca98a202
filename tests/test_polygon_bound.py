"""The polygon bound of the worst-case search: the multi-affine forms it reads (exact at every
point, against complex steps of the D-H rows), its bound over boxes (never below sampled values
or corners, on random chains and published arms), and what it certifies (Panda's sigma_r)."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))

import chains_suite as cs
from conftest import build, chain_rows, complex_step_jacobian, too_large

from kinsens.analysis.worstcase import gram as G
from kinsens.analysis.worstcase.bounders import GramBounder
from kinsens.analysis.worstcase.config import DEFAULT_CONFIG
from kinsens.analysis.worstcase.polygon import multiaffine_tensor
from kinsens.analysis.worstcase.search import RTOL, maximize_index
from kinsens.core.errors import ChainError


def _prepared(chain, which):
    rho_all = np.asarray(chain.rho(None), dtype=float)
    prep = G.prepare_index(chain, which, tuple(r > 0 for r in rho_all))
    return prep, rho_all[list(prep.cols)]


def _configurations(chain, prep, X, rng):
    """Full configurations (n, chain.n) for points X (n, k) of the searched variables: the
    variables a merged one stands for at 0, every other variable anywhere in its travel (the
    Gram matrix does not depend on them)."""
    Q = np.array([[rng.uniform(lo, hi) for lo, hi in chain.ranges] for _ in range(X.shape[0])])
    for _, ws in prep.merged:
        for w, _sign in ws:
            Q[:, w] = 0.0
    Q[:, list(prep.searched_idx)] = X
    return Q


def _exact_F(chain, prep, rho, signs, Q):
    """F_s = |J_c (rho s)|^2 at configurations Q, from complex steps of the D-H rows, (n, nS)."""
    rows = slice(3, 6) if prep.which == "r" else slice(0, 3)
    out = []
    for q in Q:
        Jc = complex_step_jacobian(chain, q)[rows][:, list(prep.cols)]
        out.append(((Jc @ (signs * rho).T) ** 2).sum(axis=0))
    return np.array(out)


def _boxes(chain, prep, rng, n, width):
    k = len(prep.searched)
    lo, hi = np.empty((n, k)), np.empty((n, k))
    for j, ang in enumerate(prep.polygon.angles):
        if ang:
            c = rng.uniform(-np.pi, np.pi, n)
            w = width
        else:
            t0, t1 = chain.ranges[prep.searched_idx[j]]
            c = rng.uniform(t0, t1, n)
            w = width * (t1 - t0) / 3.0
        lo[:, j], hi[:, j] = c - w / 2, c + w / 2
    return lo, hi


def _check_bound(chain, prep, rho, rng, widths=(1.8, 0.4), n=4, samples=6, compare=True):
    """The polygon bound over boxes: equal to F_s on point boxes (up to its rounding pad), above
    F_s at samples, at every corner and at the arcs' midpoints; with *compare*, tighter than the
    interval forms on most boxes."""
    B = GramBounder(prep, rho)
    assert B.polygon is not None
    ns, k = B.ns, B.k
    pairs = lambda m: (np.repeat(np.arange(m), ns), np.tile(np.arange(ns), m))  # noqa: E731
    # a point box: every vertex is the point, so the bound is the value there (the forms are exact);
    # the bound adds its rounding pad, 1e-12 of the coefficients' magnitude (squared: column form)
    X = _boxes(chain, prep, rng, 4, 0.0)[0]
    bi, si = pairs(4)
    pb = B.polygon.bound(X, X, bi, si).reshape(4, ns)
    F = _exact_F(chain, prep, rho, B.signs, _configurations(chain, prep, X, rng))
    mag = B.polygon.magnitude ** (2 if B.polygon.squared else 1)
    scale = F.max()
    assert np.all(pb >= F * (1 - 1e-9) - 1e-12 * scale)
    assert np.all(pb <= F * (1 + 1e-9) + 2e-12 * mag + 1e-12 * scale)
    # the corners, and the corners with one variable at mid-arc (where a polygon missing the
    # tangents' crossings falls short)
    base = np.array(list(itertools.product((0.0, 1.0), repeat=k)))
    mids = [np.where(np.arange(k) == j, 0.5, c) for c in base for j in range(k)]
    corners = np.unique(np.vstack([base, *mids]), axis=0)
    for width in widths:
        lo, hi = _boxes(chain, prep, rng, n, width)
        bi, si = pairs(n)
        pb = B.polygon.bound(lo, hi, bi, si).reshape(n, ns)
        for b in range(n):
            U = np.vstack([rng.random((samples, k)), corners])
            X = lo[b] + U * (hi[b] - lo[b])
            F = _exact_F(chain, prep, rho, B.signs, _configurations(chain, prep, X, rng))
            assert np.all(F <= pb[b] * (1 + 1e-9) + 1e-12 * scale), (width, float((F / pb[b]).max()))
        if compare and width <= 0.4:
            # where the enclosures lose to dependency, the polygon bound is tighter on most pairs
            keep = B.polygon
            B.polygon = None
            try:
                ub = B.boxes(lo, hi, np.ones((n, ns), dtype=bool), np.inf)[0]
            finally:
                B.polygon = keep
            assert (pb < ub).mean() >= 0.9


@pytest.mark.parametrize("builder,which,form", [
    (cs.panda, "r", "gram"),
    (cs.panda, "p", "columns"),
    (cs.puma560, "r", "gram"),  # q2 + q3 merged (parallel axes)
    (cs.jaco, "r", "gram"),  # q2 - q3 merged (antiparallel axes)
    (cs.stanford, "p", "columns"),  # a prismatic stage among the angles
])
def test_the_polygon_bound_holds_on_published_arms(builder, which, form):
    chain = builder()
    prep, rho = _prepared(chain, which)
    assert prep.method == "gram" and prep.polygon.form == form
    assert len(prep.polygon.angles) == len(prep.searched)
    _check_bound(chain, prep, rho, np.random.default_rng(3))


def _ungeared(rows_conv):
    """The rows with every joint's rate 1 or -1 (a geared stage, theta = 2 q, has no polygon form)."""
    rows, convention = rows_conv
    out = []
    for row in rows:
        row = dict(row)
        for key in ("d", "theta"):
            row[key] = row[key].replace("-1/2*", "-").replace("2*", "")
        out.append(row)
    return out, convention


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chain_rows(min_stages=3, max_stages=5).map(_ungeared), st.sampled_from("rp"), st.integers(0, 2**32 - 1))
def test_the_polygon_bound_holds_on_random_chains(rows_conv, which, seed):
    # (about 2 in 5 of these chains' indices have a polygon form; the others depend on no variable,
    # or take the numeric path)
    rows, convention = rows_conv
    try:
        chain = build(rows, convention)
        prep, rho = _prepared(chain, which)
    except ChainError as exc:  # pragma: no cover - past the closed-form limit: no symbolic columns
        assert too_large(exc) or "no closed form" in str(exc), exc
        return
    if prep.method != "gram" or prep.polygon is None:
        return
    _check_bound(chain, prep, rho, np.random.default_rng(seed), widths=(1.8, 0.2), n=3, samples=4, compare=False)


def test_entries_with_second_harmonics_get_no_polygon_form():
    x, y = (sympy.Symbol(v, real=True) for v in ("q_a", "q_b"))
    syms = {"q_a": x, "q_b": y}
    cos, sin = sympy.cos, sympy.sin
    # first harmonics in each variable (products included), and a square that reduces to one
    ok = [cos(x) * sin(y) + 3, sin(x) ** 2 + cos(x) ** 2 + cos(y), cos(x + y)]
    T = multiaffine_tensor(ok, ("q_a", "q_b"), (True, True), syms, np.inf, DEFAULT_CONFIG)
    assert T is not None and T.shape == (3, 9)
    assert T[0, 0] == 3 and T[0, 1 * 3 + 2] == 1  # basis (1, cos, sin): cos(x) sin(y) at (1, 2)
    assert T[1, 0] == 1 and T[1, 1] == 1
    assert T[2, 4] == 1 and T[2, 8] == -1  # cos x cos y - sin x sin y
    for bad in (cos(2 * x), sin(x) ** 2, sin(x) * cos(x) * cos(y), x * cos(y)):
        assert multiaffine_tensor([bad], ("q_a", "q_b"), (True, True), syms, np.inf, DEFAULT_CONFIG) is None
    # a displacement enters affinely or not at all
    d = sympy.Symbol("d_a", real=True)
    syms = {"d_a": d, "q_b": y}
    assert multiaffine_tensor([d * cos(y)], ("d_a", "q_b"), (False, True), syms, np.inf, DEFAULT_CONFIG) is not None
    assert multiaffine_tensor([d**2], ("d_a", "q_b"), (False, True), syms, np.inf, DEFAULT_CONFIG) is None


def test_panda_sigma_r_certifies_with_the_polygon_bound():
    # 7 columns over 5 angles, one at its travel's end: the interval forms left a gap of 1.2e-2
    # after 16e6 work units; the polygon bound certifies within them
    chain = cs.panda()
    r = maximize_index(chain, "r", None, budget=16_000_000)
    assert r.method == "gram" and r.certified and r.gap <= RTOL
    # never below a careful local search, the bound never below sampled values
    from scipy.optimize import minimize

    prep, rho = _prepared(chain, "r")
    B = GramBounder(prep, rho)
    lo = np.array([chain.ranges[i][0] for i in prep.searched_idx])
    hi = np.array([chain.ranges[i][1] for i in prep.searched_idx])
    rng = np.random.default_rng(7)
    X = lo + rng.random((4000, lo.size)) * (hi - lo)
    f = B.point_lower(X)[1]
    assert np.sqrt(f.max()) <= r.bound
    best = -np.inf
    for x0 in X[np.argsort(f)[-4:]]:
        res = minimize(lambda x: -B.point_lower(np.clip(x, lo, hi)[None])[1][0], x0, method="Nelder-Mead",
                       options={"xatol": 1e-9, "fatol": 1e-22, "maxiter": 4000})
        best = max(best, -res.fun)
    assert r.value >= np.sqrt(best) * (1 - 1e-9)
