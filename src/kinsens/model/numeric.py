"""The Jacobian of a chain at a few configurations straight from its stages (no generated code).

The worst-case search evaluates the generated kernels (:mod:`kinsens.codegen.kernels`).
Generating the kernel of a long chain takes seconds (a 64-stage composed kernel: several);
when a time limit leaves no room for it, :func:`jacobian_at` gives the Jacobian at the
configurations the search still reports: each stage's placement is evaluated once per
chain (sympy, to 20 digits), the motions per configuration, the products in numpy.

The same model as the kernels: ``F_i = F_{i-1} placement_i Motion(axis_i, motion_i)`` from
the chain's ``base_transform``, the tool point ``F_{n-1} tool_transform``; a revolute stage's
column is ``rate (z x (p - o)); rate z``, a prismatic one's ``rate z; 0``, with ``z`` its axis
and ``o`` its placed frame's origin in the model frame, ``rate = d motion / d q``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
import sympy

from kinsens.model.chain import Chain

__all__ = ["jacobian_at"]


@lru_cache(maxsize=16)
def _fixed(chain: Chain) -> tuple[np.ndarray, tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray, dict]:
    """(base, placements, unit axes, tool) as floats, and the parameters' exact values."""
    env = {sym: chain.exact_parameter(name) for sym, name in zip(chain.parameter_symbols, chain.parameters)}

    def num(m: Any) -> np.ndarray:
        return np.array(sympy.Matrix(m).xreplace(env).evalf(20), dtype=float)

    placements = tuple(num(st.placement) for st in chain.stages)
    axes = tuple(num(sympy.Matrix(st.axis)).reshape(3) for st in chain.stages)
    return num(chain.base_transform), placements, axes, num(chain.tool_transform), env


def _motion(joint: str, u: np.ndarray, m: float) -> np.ndarray:
    """4 x 4 motion: a translation ``u m`` or the rotation by *m* about the unit axis *u* (Rodrigues)."""
    out = np.eye(4)
    if joint == "prismatic":
        out[:3, 3] = u * m
        return out
    c, s = np.cos(m), np.sin(m)
    ux = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    out[:3, :3] = c * np.eye(3) + s * ux + (1.0 - c) * np.outer(u, u)
    return out


def jacobian_at(chain: Chain, Q: Any) -> np.ndarray:
    """Jacobian ``[J_v; J_w]`` of *chain* at configurations *Q*, as :func:`kinsens.codegen.kernels.jacobian` gives it.

    Parameters
    ----------
    chain : Chain
    Q : array_like, shape (N, n) or (n,)
        Joint values, SI, stage order (a few: each costs two sympy evaluations per stage).

    Returns
    -------
    ndarray, shape (N, 6, n) or (6, n)
        In the model frame (``base_transform`` applied), with the chain's parameter values.
    """
    q2 = np.atleast_2d(np.asarray(Q, dtype=float))
    out = np.stack([_at(chain, tuple(float(v) for v in q)) for q in q2]) if q2.shape[0] else np.zeros((0, 6, chain.n))
    return out[0] if np.ndim(Q) == 1 else out


@lru_cache(maxsize=64)
def _at(chain: Chain, q: tuple[float, ...]) -> np.ndarray:
    """The Jacobian at one configuration (cached: both indices ask for the one at mid-travel)."""
    base, placements, axes, tool, env = _fixed(chain)
    at = {**env, **{st.symbol: sympy.Float(v, 30) for st, v in zip(chain.stages, q)}}
    t = base
    points, dirs = [], []
    for st, placed, u in zip(chain.stages, placements, axes):
        before = t @ placed
        rate = float(st.rate.xreplace(at).evalf(20))
        dirs.append(rate * (before[:3, :3] @ u))
        points.append(before[:3, 3])
        t = before @ _motion(st.joint, u, float(st.motion.xreplace(at).evalf(20)))
    p = (t @ tool)[:3, 3]
    out = np.zeros((6, chain.n))
    for i, st in enumerate(chain.stages):
        if st.joint == "revolute":
            out[:3, i] = np.cross(dirs[i], p - points[i])
            out[3:, i] = dirs[i]
        else:
            out[:3, i] = dirs[i]
    out.setflags(write=False)
    return out
