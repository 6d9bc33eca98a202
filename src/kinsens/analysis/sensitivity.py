"""Kinematic-sensitivity indices sigma_r and sigma_p, exact for any number of stages.

For a configuration ``q`` with Jacobian ``J = [J_v; J_w]`` (6 x n, D-H frame 0)
and error half-widths ``rho`` (one per stage, 0 for a locked stage)::

    sigma_r = max ||J_w e||_2,   sigma_p = max ||J_v e||_2   over   |e_i| <= rho_i.

The image of the box under a 3 x n block ``B`` of ``J`` is the zonotope
``Z = sum_i [-g_i, g_i]`` with generators ``g_i = B[:, i] * rho_i`` (m or rad).
``||x||`` is convex, so its maximum over ``Z`` is attained at a vertex, i.e. at
``x = G s`` for a sign vector ``s`` in ``{-1, +1}^n``.  Two exact methods:

* **brute force** over the ``2^(n-1)`` sign vectors (``s`` and ``-s`` give the
  same norm), used when few columns are left after the reductions below;
* **zonotope**: the vertices of ``Z`` are the support points
  ``x(u) = sum_i sign(g_i . u) g_i`` of the directions ``u`` in the cells of the
  arrangement of great circles ``g_i . u = 0`` on the unit sphere.  Every cell
  touches an intersection point ``v = g_i x g_j`` (i < j, non-parallel).  A
  cell around ``v`` lies between two consecutive rays of two different circles
  through ``v``; take the one of lower index, ``i`` of a pair meeting at ``v``:
  the cell is reached from ``v`` by moving along circle ``i`` (direction
  ``w = +-(v x g_i)``) and then off it to one side (``+-g_i``).  The sign of
  ``g_l . u`` at that point is decided lexicographically by ``g_l . v``, then
  ``g_l . w``, then ``g_l . g_i`` (``v, w, g_i`` are orthogonal, so one of the
  three is nonzero for every nonzero ``g_l``; the third decides exactly the
  generators parallel to ``g_i``).  Candidates from ``-v`` are negations of
  those from ``v``, so 4 candidates per pair suffice, ``2 n(n-1)`` in all,
  plus the sign vector aligned with the largest generator (all generators
  parallel).  Every candidate is a sign vector, hence a point of ``Z``: the
  maximum over them never exceeds the true maximum, and since they include
  the sign vector of every cell it equals it.  Zero, parallel (also opposite)
  and coplanar generators are handled by the same rule, with decisions
  ``|cos| <= tol`` counted as zero.  The arrangement of ``n`` great circles has
  at most ``n^2 - n + 2`` cells, so ``Z`` has at most ``n^2 - n + 2`` vertices
  (the bound in the paper notes, checked in the tests with a convex hull);
  the method costs ``O(n^3)`` per configuration instead of ``O(n 2^n)``.

Before either method, columns with ``rho_i = 0`` or that are zero at every
configuration of the batch are dropped, and columns parallel at every
configuration are merged (``[-a, a] + [-c a, c a] = [-(1+|c|) a, (1+|c|) a]``,
exact): for the paper's chains this leaves only a few columns.

:func:`sigma` evaluates the indices of a :class:`~kinsens.model.chain.Chain` on a
batch of configurations through its numeric kernel (:mod:`kinsens.codegen.kernels`).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from kinsens.core.arrays import real_array, real_number
from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain

__all__ = [
    "sigma",
    "sigma_from_jacobian",
    "brute_force_sigma",
    "max_norm_zonotope",
    "max_norm_brute",
    "max_norm_vertex",
    "max_norm_signs",
    "configurations",
    "BRUTE_FORCE_MAX",
    "FUSED_MAX",
]

#: Largest number of (reduced) columns for which :func:`sigma_from_jacobian`
#: enumerates all sign vectors; above it the zonotope method is used.
BRUTE_FORCE_MAX = 10

#: :func:`sigma` uses a generated kernel's fused ``sigma`` only when its
#: ``SIGMA_ENUMERATED`` (the most columns it enumerates) is at most this.  At 12 columns the
#: fused kernel's 2048 sign vectors took 21-33 ms for 1-600 configurations, the zonotope method
#: 5-28 ms (and as long for 20,000); at 11 the fused kernel is faster for large batches.
FUSED_MAX = 11

#: Relative tolerance of the sign and parallelism decisions.
TOL = 1e-12

# elements per temporary array: bounds the memory of one chunk (~8 MB of float64)
_CHUNK_ELEMENTS = 1 << 20
# configurations per block of sigma_from_jacobian (the column reductions are per block)
_CONFIG_CHUNK = 1 << 15
# configurations per call of a fused kernel by sigma (its (chunk, 2) output is 1 MiB)
_FUSED_CHUNK = 1 << 16


# ---------------------------------------------------------------------------
# chain level


def configurations(chain: Chain, Q: Any, *, finite: bool = True) -> np.ndarray:
    """Configurations as a float array in stage order.

    Parameters
    ----------
    chain : Chain
    Q : array_like of shape (N, n) or (n,), or Mapping
        Joint values in SI (metres, radians) in stage order, or a mapping
        variable name -> value (scalar or array of shape (N,)) naming every
        variable of the chain.
    finite : bool, default True
        Refuse NaN and infinities here; False leaves that to the kernel the
        array is passed to (a mapping's values are always checked here).

    Returns
    -------
    ndarray, shape (N, n) or (n,)

    Raises
    ------
    UsageError
        If the shape does not match the chain or a variable is missing or unknown.
    """
    if isinstance(Q, Mapping):
        unknown = sorted(set(Q) - set(chain.variables))
        missing = [v for v in chain.variables if v not in Q]
        if unknown or missing:
            raise UsageError(
                f"configuration of chain {chain.name}: "
                + (f"unknown variables {', '.join(unknown)}; " if unknown else "")
                + (f"missing variables {', '.join(missing)}; " if missing else "")
                + f"variables are {', '.join(chain.variables)}"
            )
        try:
            cols = np.broadcast_arrays(*[real_array(Q[v], f"configuration value {v!r}") for v in chain.variables])
        except ValueError as exc:
            if isinstance(exc, UsageError):
                raise
            raise UsageError(f"configuration of chain {chain.name}: the variables' arrays do not broadcast together") from None
        return np.stack(cols, axis=-1)
    arr = real_array(Q, f"configurations Q of chain {chain.name}", finite=finite)
    if arr.ndim not in (1, 2) or arr.shape[-1] != chain.n:
        raise UsageError(f"configurations of chain {chain.name} must have shape (N, {chain.n}) or ({chain.n},), got {arr.shape}")
    return arr


def _parameters(chain: Chain, params: Mapping[str, float] | None) -> dict[str, float]:
    values = dict(chain.parameters)
    for key, value in (params or {}).items():
        if key not in values:
            known = ", ".join(values) or "none"
            raise UsageError(f"unknown parameter {key!r} of chain {chain.name} (known: {known})")
        values[key] = real_number(value, f"parameter {key!r} (metres)")
    return values


def sigma(
    chain: Chain,
    Q: Any,
    active: str | Iterable[str] | None = None,
    params: Mapping[str, float] | None = None,
) -> tuple[Any, Any]:
    """Sensitivity indices of *chain* at configurations *Q*.

    Parameters
    ----------
    chain : Chain
    Q : array_like of shape (N, n) or (n,), or Mapping
        Joint values, SI (metres, radians), stage order; or a mapping
        variable -> value (see :func:`configurations`).
    active : None, str or iterable of str
        Stages that move: None for all, a scenario name, or stage names.
        Locked stages contribute no error.
    params : Mapping[str, float], optional
        Geometry parameter values (metres) replacing the chain's.

    Returns
    -------
    sigma_r, sigma_p : ndarray of shape (N,), or float for a single (n,) configuration
        ``max ||J_w e||`` (rad) and ``max ||J_v e||`` (m) over ``|e_i| <= rho_i``,
        ``rho = chain.rho(active)``.

    Raises
    ------
    UsageError
        For an unknown scenario, stage or parameter name, an empty *active*
        (no stage named: use None for every stage), or a bad shape.
    """
    from kinsens.codegen import kernels  # numeric kernels are loaded on first use

    if active is not None and not isinstance(active, str):
        active = tuple(active)
        if not active:  # as the command line refuses an empty --active
            raise UsageError(f"active=[] names no stage of chain {chain.name}: give stage names "
                             f"({', '.join(chain.stage_names)}), a scenario, or None for every stage")
    rho = np.asarray(chain.rho(active), dtype=float)
    values = _parameters(chain, params)
    # the kernel's methods refuse NaN and infinities in Q (once, chunk by chunk): not here too
    arr = configurations(chain, Q, finite=False)
    single = arr.ndim == 1
    Q2 = np.atleast_2d(arr)
    kernel = kernels.load(chain)
    enumerated = getattr(kernel, "SIGMA_ENUMERATED", None)
    fused = getattr(kernel, "sigma", None)
    if fused is not None and enumerated is not None and int(enumerated) <= FUSED_MAX:
        if single:
            out = fused(Q2, rho, values)
            return float(out[0, 0]), float(out[0, 1])
        return _fused_columns(fused, Q2, rho, values)
    out = sigma_from_jacobian(kernel.jacobian(Q2, values), rho)
    if single:
        return float(out[0, 0]), float(out[0, 1])
    return out[:, 0].copy(), out[:, 1].copy()


def _fused_columns(fused: Any, Q: np.ndarray, rho: np.ndarray, values: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """sigma_r and sigma_p of a fused kernel as two arrays, through one (chunk, 2) buffer.

    The kernel writes rows (sigma_r, sigma_p); copying the columns of a buffer
    that stays in cache costs less than writing an (N, 2) array and copying
    its columns out of memory (two passes over N pairs, page faults included).
    """
    N = Q.shape[0]
    if N <= _FUSED_CHUNK:
        out = fused(Q, rho, values)
        return out[:, 0].copy(), out[:, 1].copy()
    sr, sp = np.empty(N), np.empty(N)
    buf = np.empty((_FUSED_CHUNK, 2))
    for start in range(0, N, _FUSED_CHUNK):
        stop = min(start + _FUSED_CHUNK, N)
        part = fused(Q[start:stop], rho, values, buf[: stop - start])
        sr[start:stop] = part[:, 0]
        sp[start:stop] = part[:, 1]
    return sr, sp


# ---------------------------------------------------------------------------
# Jacobian level


def _as_batch(J: Any, rho: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    J = real_array(J, "J")
    single = J.ndim == 2
    J3 = J[None] if single else J
    if J3.ndim != 3 or J3.shape[1] != 6:
        raise ValueError(f"J must have shape (N, 6, n) or (6, n), got {J.shape}")
    rho = real_array(rho, "rho").reshape(-1)
    if rho.shape[0] != J3.shape[2]:
        raise ValueError(f"rho has {rho.shape[0]} entries, J has {J3.shape[2]} columns")
    if np.any(rho < 0) or not np.all(np.isfinite(rho)):
        raise ValueError("rho must be finite and non-negative")
    return J3, rho, single


def sigma_from_jacobian(J: Any, rho: Any, *, method: str = "auto", tol: float = TOL) -> np.ndarray:
    """Exact sigma_r, sigma_p from Jacobians, for any number of columns.

    Parameters
    ----------
    J : array_like, shape (N, 6, n) or (6, n)
        Jacobians, rows vx vy vz wx wy wz (any common frame; the norms do not
        depend on it), columns per stage (m or rad per joint unit).
    rho : array_like, shape (n,)
        Error half-widths per stage (SI), 0 for a locked stage.
    method : {"auto", "brute", "zonotope"}
        ``auto`` enumerates sign vectors when at most :data:`BRUTE_FORCE_MAX`
        columns remain after the reductions, else uses the zonotope method.
    tol : float
        Relative tolerance of the sign and parallelism decisions.

    Returns
    -------
    ndarray, shape (N, 2) or (2,)
        Columns sigma_r [rad], sigma_p [m].
    """
    if method not in ("auto", "brute", "zonotope"):
        raise ValueError(f"unknown method {method!r}")
    J3, rho, single = _as_batch(J, rho)
    N = J3.shape[0]
    out = np.empty((N, 2))
    moving = np.flatnonzero(rho > 0)  # locked stages contribute nothing
    for start in range(0, N, _CONFIG_CHUNK):
        Jc = J3[start : start + _CONFIG_CHUNK][:, :, moving] * rho[moving]
        for col, rows in ((0, slice(3, 6)), (1, slice(0, 3))):
            G = _reduce(Jc[:, rows, :], tol)
            out[start : start + _CONFIG_CHUNK, col] = max_norm_vertex(G, method=method, tol=tol)
    return out[0] if single else out


def brute_force_sigma(J: Any, rho: Any) -> np.ndarray:
    """Reference sigma_r, sigma_p by enumerating every vertex of the box.

    No reductions, no shortcuts: ``max_s ||J_w diag(rho) s||`` and
    ``max_s ||J_v diag(rho) s||`` over all ``2^(n-1)`` sign vectors with
    ``s_0 = +1`` (``-s`` gives the same norm).

    Parameters
    ----------
    J : array_like, shape (N, 6, n) or (6, n)
    rho : array_like, shape (n,)

    Returns
    -------
    ndarray, shape (N, 2) or (2,)
        Columns sigma_r [rad], sigma_p [m].
    """
    J3, rho, single = _as_batch(J, rho)
    n = J3.shape[2]
    if n > 24:
        raise ValueError(f"brute force over 2^{n - 1} sign vectors is not feasible")
    best = np.zeros((J3.shape[0], 2))
    # deliberately plain (shares no code with the methods it checks): all sign
    # vectors with s_0 = +1, 4096 at a time
    signs = itertools.product((1.0, -1.0), repeat=max(n - 1, 0))
    while True:
        block = [(1.0, *rest) for rest in itertools.islice(signs, 4096)]
        if not block:
            break
        E = np.array(block)[:, :n] * rho  # (M, n) vertices of the box
        X = np.einsum("nrk,mk->nmr", J3, E)  # (N, M, 6)
        best[:, 0] = np.maximum(best[:, 0], np.sum(X[:, :, 3:6] ** 2, axis=2).max(axis=1))
        best[:, 1] = np.maximum(best[:, 1], np.sum(X[:, :, 0:3] ** 2, axis=2).max(axis=1))
    out = np.sqrt(best)
    return out[0] if single else out


# ---------------------------------------------------------------------------
# max ||G s|| over sign vectors


def max_norm_vertex(G: Any, *, method: str = "auto", tol: float = TOL) -> np.ndarray:
    """``max ||G[k] s||_2`` over ``s`` in ``{-1, +1}^m``, for every ``k``.

    Parameters
    ----------
    G : array_like, shape (N, 3, m)
        Zonotope generators (columns) per configuration.
    method : {"auto", "brute", "zonotope"}
    tol : float

    Returns
    -------
    ndarray, shape (N,)
    """
    G = np.asarray(G, dtype=float)
    m = G.shape[2]
    if m == 0:
        return np.zeros(G.shape[0])
    if m == 1:
        return np.linalg.norm(G[:, :, 0], axis=1)
    if method == "brute" or (method == "auto" and m <= BRUTE_FORCE_MAX):
        return max_norm_brute(G)
    return max_norm_zonotope(G, tol=tol)


def _sign_vectors(m: int) -> np.ndarray:
    """All sign vectors of length m with the first entry +1, shape (2^(m-1), m)."""
    if m == 0:
        return np.zeros((1, 0))
    k = np.arange(1 << (m - 1))[:, None]
    bits = (k >> np.arange(m - 2, -1, -1)[None, :]) & 1  # (2^(m-1), m-1), first row all 0
    return np.hstack([np.ones((k.shape[0], 1)), 1.0 - 2.0 * bits])


def max_norm_brute(G: Any) -> np.ndarray:
    """``max ||G[k] s||`` by enumerating the ``2^(m-1)`` sign vectors (``s_0 = +1``).

    Parameters
    ----------
    G : array_like, shape (N, 3, m)

    Returns
    -------
    ndarray, shape (N,)
    """
    G = np.asarray(G, dtype=float)
    N, _, m = G.shape
    if m == 0:
        return np.zeros(N)
    if m > 24:
        raise ValueError(f"brute force over 2^{m - 1} sign vectors is not feasible")
    best = np.zeros(N)
    low = min(m - 1, 16)  # sign vectors in blocks of at most 2^16
    inner = _sign_vectors(low + 1)[:, 1:]  # (2^low, low)
    highs = _sign_vectors(m - low)[:, 1:]  # (2^(m-1-low), m-1-low)
    rows = max(1, _CHUNK_ELEMENTS // (3 * inner.shape[0]))
    for hi in highs:
        S = np.hstack([np.ones((inner.shape[0], 1)), np.broadcast_to(hi, (inner.shape[0], hi.size)), inner])
        for start in range(0, N, rows):
            Gc = np.ascontiguousarray(G[start : start + rows])
            X = (Gc.reshape(-1, m) @ S.T).reshape(Gc.shape[0], 3, S.shape[0])  # one GEMM
            np.maximum(best[start : start + rows], np.einsum("nck,nck->nk", X, X).max(axis=1), out=best[start : start + rows])
    return np.sqrt(best)


def _signs(x: np.ndarray) -> np.ndarray:
    s = np.sign(x)
    s[s == 0] = 1.0
    return s


def max_norm_zonotope(G: Any, *, tol: float = TOL) -> np.ndarray:
    """``max ||G[k] s||`` over sign vectors by the exact zonotope-vertex method.

    See the module docstring: 4 candidate sign vectors from every pair of
    generators (the cells of the great-circle arrangement around
    ``g_i x g_j``) and the sign vector aligned with the largest generator.
    ``O(m^3)`` time per configuration; the batch is processed in chunks of
    bounded memory.

    Parameters
    ----------
    G : array_like, shape (N, 3, m)
        Generators per configuration.  Zero, parallel and coplanar generators
        are allowed.
    tol : float
        A dot product ``g_l . v`` counts as zero when
        ``|g_l . v| <= tol |g_l| |v|``; two generators count as parallel
        when the sine of their angle is at most ``tol``.

    Returns
    -------
    ndarray, shape (N,)
    """
    G = np.asarray(G, dtype=float)
    N, _, m = G.shape
    if m == 0:
        return np.zeros(N)
    if m == 1:
        return np.linalg.norm(G[:, :, 0], axis=1)
    ii, jj = np.triu_indices(m, 1)
    P = ii.size
    chunk = max(1, (_CHUNK_ELEMENTS // 2) // (P * m))
    out = np.empty(N)
    for start in range(0, N, chunk):
        out[start : start + chunk] = _zonotope_chunk(G[start : start + chunk], ii, jj, tol)
    return out


def max_norm_signs(G: Any, *, tol: float = TOL) -> tuple[np.ndarray, np.ndarray]:
    """``max ||G[k] s||`` over sign vectors and a sign vector attaining it.

    The same candidates as :func:`max_norm_vertex` (every sign vector for at
    most :data:`BRUTE_FORCE_MAX` columns, else those of the zonotope method),
    keeping the best one.

    Parameters
    ----------
    G : array_like, shape (N, 3, m)
        Generators per configuration.
    tol : float

    Returns
    -------
    values : ndarray, shape (N,)
    signs : ndarray, shape (N, m)
        Entries +1 or -1 with ``||G[k] signs[k]|| = values[k]``.
    """
    G = np.asarray(G, dtype=float)
    N, _, m = G.shape
    if m == 0:
        return np.zeros(N), np.zeros((N, 0))
    if m <= BRUTE_FORCE_MAX:
        S = _sign_vectors(m)  # (2^(m-1), m)
        X = np.einsum("ncm,km->nkc", G, S)
        F = np.einsum("nkc,nkc->nk", X, X)
        k = np.argmax(F, axis=1)
        return np.sqrt(F[np.arange(N), k]), S[k]
    values = np.empty(N)
    signs = np.ones((N, m))
    for n in range(N):
        # drop zero columns and merge parallel ones first (exact; fewer pairs), then map the signs back
        g = G[n]
        norms = np.linalg.norm(g, axis=0)
        scale = norms.sum()
        keep: list[int] = []
        follow: dict[int, tuple[int, float]] = {}  # column -> (representative, sign relative to it)
        for k in np.argsort(-norms, kind="stable"):
            if norms[k] <= 1e-15 * scale:
                continue
            for r in keep:
                if np.linalg.norm(np.cross(g[:, r], g[:, k])) <= tol * norms[r] * norms[k]:
                    follow[int(k)] = (r, 1.0 if float(g[:, r] @ g[:, k]) >= 0 else -1.0)
                    break
            else:
                keep.append(int(k))
        merged = g[:, keep].copy()
        for k, (r, sgn) in follow.items():
            merged[:, keep.index(r)] += sgn * g[:, k]
        if len(keep) <= BRUTE_FORCE_MAX:
            v, sg = max_norm_signs(merged[None])
        else:
            ii, jj = np.triu_indices(len(keep), 1)
            v, sg = _zonotope_chunk(merged[None], ii, jj, tol, want_signs=True)
        for pos, r in enumerate(keep):
            signs[n, r] = sg[0, pos]
        for k, (r, sgn) in follow.items():
            signs[n, k] = sgn * signs[n, r]
        values[n] = float(np.linalg.norm(g @ signs[n])) if keep else 0.0
        values[n] = max(values[n], float(v[0]))
    return values, signs


def _zonotope_chunk(G: np.ndarray, ii: np.ndarray, jj: np.ndarray, tol: float, want_signs: bool = False) -> Any:
    GT = np.ascontiguousarray(np.swapaxes(G, 1, 2))  # (N, m, 3): generators as rows
    gn = np.linalg.norm(GT, axis=2)  # (N, m)
    # unit generators (zero ones stay zero): the sign tests are then plain |dot| > tol
    UT = GT / np.where(gn > 0, gn, 1.0)[:, :, None]
    U = np.swapaxes(UT, 1, 2)  # (N, 3, m)
    Ui, Uj = UT[:, ii, :], UT[:, jj, :]  # (N, P, 3)
    V = np.cross(Ui, Uj)  # intersection points of circles i and j (|V| = sin of the angle)
    vn = np.linalg.norm(V, axis=2, keepdims=True)
    V = np.where(vn > tol, V / np.where(vn > 0, vn, 1.0), 0.0)  # parallel pairs: no point
    D = V @ U  # (N, P, m): cosine between g_l and v
    decided1 = np.abs(D) > tol
    X1 = (np.sign(D) * decided1) @ GT  # (N, P, 3): the entries fixed by v
    best = np.zeros(G.shape[0])
    # moving along circle i only is enough: every cell around v is bounded by two
    # circles through v, and the one of lower index is "i" of a pair at v
    W = np.cross(V, Ui)  # unit tangent of circle i at v (zero if v is)
    DW = W @ U
    decided2 = (np.abs(DW) > tol) & ~decided1
    X2 = (np.sign(DW) * decided2) @ GT  # the entries fixed by w
    # the rest is parallel to g_i (or zero): s_l = s_i sign(g_l . g_i)
    rest = ~(decided1 | decided2)
    S3 = np.copysign(rest, Ui @ U)
    X3 = S3 @ GT
    if want_signs:  # one configuration at a time: keep the best candidate's sign vector
        S1, S2 = np.sign(D) * decided1, np.sign(DW) * decided2
        best_s = np.ones(G.shape[2])
    for ws in (1.0, -1.0):
        base = X1 + ws * X2
        for ks in (1.0, -1.0):
            X = base + ks * X3
            F = np.einsum("npc,npc->np", X, X)
            if want_signs:
                p = int(np.argmax(F[0]))
                if F[0, p] > best[0]:
                    best_s = _signs(S1[0, p] + ws * S2[0, p] + ks * S3[0, p])
            np.maximum(best, F.max(axis=1), out=best)
    # the sign vector aligned with the largest generator (all-parallel sets have no v)
    kmax = np.argmax(gn, axis=1)
    gk = GT[np.arange(G.shape[0]), kmax]  # (N, 3)
    s = _signs(np.einsum("nmc,nc->nm", GT, gk))
    x = np.einsum("nmc,nm->nc", GT, s)
    fx = np.einsum("nc,nc->n", x, x)
    if want_signs:
        if fx[0] > best[0]:
            best_s = s[0]
        np.maximum(best, fx, out=best)
        return np.sqrt(best), best_s[None, :]
    np.maximum(best, fx, out=best)
    return np.sqrt(best)


def _reduce(G: np.ndarray, tol: float) -> np.ndarray:
    """Drop zero columns and merge columns parallel at every configuration (exact).

    Parameters
    ----------
    G : ndarray, shape (N, 3, m)

    Returns
    -------
    ndarray, shape (N, 3, m') with m' <= m
        Generators whose zonotope equals that of *G* at every configuration.
    """
    N, _, m = G.shape
    if N == 0 or m == 0:
        return G
    cols = np.moveaxis(G, 2, 0).copy()  # (m, N, 3): one contiguous array per column
    norms = np.sqrt(np.einsum("mnc,mnc->mn", cols, cols))  # (m, N)
    scale = norms.sum(axis=0)  # (N,)
    keep = [i for i in range(m) if np.any(norms[i] > 1e-15 * scale)]
    probe = slice(0, min(N, 16))  # most pairs are told apart by a few configurations

    def parallel(a: np.ndarray, b: np.ndarray, rows: slice) -> bool:
        cross = np.linalg.norm(np.cross(a[rows], b[rows]), axis=1)
        na, nb = np.linalg.norm(a[rows], axis=1), np.linalg.norm(b[rows], axis=1)
        return bool(np.all(cross <= tol * na * nb))

    # the probe test of every pair of the columns as given, at once (the same arithmetic as
    # parallel(): a 64-column block took 0.2 s pair by pair, whatever its number of configurations)
    probed = cols[keep][:, probe, :] if keep else np.zeros((0, 0, 3))
    pn = np.linalg.norm(probed, axis=2)
    candidate = np.zeros((len(keep), len(keep)), dtype=bool)
    for i in range(len(keep)):
        cross = np.linalg.norm(np.cross(probed[i][None, :, :], probed[i + 1 :]), axis=2)
        candidate[i, i + 1 :] = np.all(cross <= tol * pn[i][None, :] * pn[i + 1 :], axis=1)
    merged: list[np.ndarray] = []
    used = set()
    for pos, a in enumerate(keep):
        if a in used:
            continue
        ga = original = cols[a]
        for later, b in enumerate(keep[pos + 1 :], start=pos + 1):
            if b in used or (ga is original and not candidate[pos, later]):
                continue
            gb = cols[b]
            if parallel(ga, gb, probe) and parallel(ga, gb, slice(None)):
                # [-ga, ga] + [-gb, gb] with gb = c ga is [-(ga + sign(c) gb), ga + sign(c) gb]
                dots = np.einsum("nc,nc->n", ga, gb)
                ga = ga + np.where(dots >= 0, 1.0, -1.0)[:, None] * gb
                used.add(b)
        merged.append(ga)
    if len(merged) == m:
        return G
    if not merged:
        return G[:, :, :0]
    return np.stack(merged, axis=2)
