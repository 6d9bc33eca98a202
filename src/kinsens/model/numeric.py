"""Numbers of a chain at a few configurations straight from its stages (no generated code).

Two readers of the one model, each evaluating sympy to 20 digits per stage:

* :func:`jacobian_at`, the Jacobian.  The worst-case search evaluates the generated kernels
  (:mod:`kinsens.codegen.kernels`); generating the kernel of a long chain takes seconds (a
  64-stage composed kernel: several), and when a time limit leaves no room for it this gives
  the Jacobian at the configurations the search still reports: each stage's placement is
  evaluated once per chain, the motions per configuration, the products in numpy.
* :func:`chain_pose`, the frames of every stage, the joint axes and the travels at one
  configuration in the user's base frame (``base_rotation`` applied): what ``kinsens draw``
  draws.  Each joint's motion is :func:`kinsens.model.transforms.joint_transform`, evaluated.

The same model as the kernels: ``F_i = F_{i-1} placement_i Motion(axis_i, motion_i)`` from
the chain's ``base_transform``, the tool point ``F_{n-1} tool_transform``; a revolute stage's
column is ``rate (z x (p - o)); rate z``, a prismatic one's ``rate z; 0``, with ``z`` its axis
and ``o`` its placed frame's origin in the model frame, ``rate = d motion / d q``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import sympy

from kinsens.model.chain import Chain, Stage
from kinsens.model.transforms import joint_transform

__all__ = ["jacobian_at", "ChainPose", "chain_pose"]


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


# ---------------------------------------------------------------------------
# frames at one configuration (the drawing of ``kinsens draw``)


@dataclass(frozen=True)
class ChainPose:
    """Frames of a chain at one configuration, in the base frame (numbers, SI).

    Attributes
    ----------
    q : tuple of float
        Joint values, stage order (m, rad).
    frames : tuple of ndarray
        4 x 4 pose of each stage's frame after its motion (where its errors act).
    axes : tuple of (ndarray, ndarray)
        Per stage, a point on the joint axis and the unit direction of positive motion.
    tool : ndarray
        4 x 4 pose of the tool frame.
    base : ndarray
        4 x 4 pose of the frame the first stage is placed in (the chain's base
        transform, after its base rotation).
    travel : tuple of (float, float)
        Per stage, the displacement (m) or angle (rad) along or about the axis
        direction from where the stage is to the two ends of its travel.
    """

    q: tuple[float, ...]
    frames: tuple[np.ndarray, ...]
    axes: tuple[tuple[np.ndarray, np.ndarray], ...]
    tool: np.ndarray
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    travel: tuple[tuple[float, float], ...] = ()


def chain_pose(chain: Chain, q: Sequence[float] | None = None) -> ChainPose:
    """Numeric frames of *chain* at *q* (default: mid-travel), in the user's base frame.

    Parameters
    ----------
    chain : Chain
    q : sequence of float, shape (n,), optional
        Joint values, stage order (m, rad); default the middle of every travel.

    Returns
    -------
    ChainPose
        Every 4 x 4 pose in the base frame (``base_rotation @ base_transform`` first), m;
        each joint's motion from :func:`kinsens.model.transforms.joint_transform`, the
        sympy matrices evaluated to 20 digits with the parameters' exact values.
    """
    if q is None:
        q = [0.5 * (lo + hi) for lo, hi in chain.ranges]
    q = [float(v) for v in q]
    env = chain.exact_values()
    env.update({s.symbol: sympy.Float(v, 30) for s, v in zip(chain.stages, q)})

    def num(m: sympy.Matrix) -> np.ndarray:
        return np.array(sympy.Matrix(m).xreplace(env).evalf(20), dtype=float)

    rot = np.eye(4)
    rot[:3, :3] = np.array(chain.base_rotation, dtype=float)
    t = rot @ num(chain.base_transform)
    base = t.copy()
    frames, axes, travel = [], [], []
    for st, v in zip(chain.stages, q):
        before = t @ num(st.placement)
        sign = np.sign(float(st.rate.xreplace(env).evalf())) or 1.0
        direction = before[:3, :3] @ np.array([float(sympy.sympify(c).xreplace(env)) for c in st.axis])
        axes.append((before[:3, 3].copy(), sign * direction))
        travel.append(tuple(sign * (_motion_at(st, env, end) - _motion_at(st, env, v)) for end in st.range))
        t = before @ num(joint_transform(st.joint, st.axis, st.motion))
        frames.append(t.copy())
    return ChainPose(tuple(q), tuple(frames), tuple(axes), t @ num(chain.tool_transform), base, tuple(travel))


def _motion_at(stage: Stage, env: dict[Any, Any], value: float) -> float:
    """The stage's displacement (m) or angle (rad) along its axis at variable *value* (the parameters from *env*)."""
    return float(stage.motion.xreplace({**env, stage.symbol: sympy.Float(value, 30)}).evalf())
