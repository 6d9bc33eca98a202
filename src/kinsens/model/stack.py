"""Stacks described as built, and their equivalent D-H tables.

A stack stage is placed like a URDF joint, relative to the frame of the stage
below it (the base frame for the first):

``F_i = F_{i-1} * Trans(origin_i) * RPY(rpy_i) * Motion(axis_i, q_i)``

with ``RPY(r, p, y) = Rz(y) Ry(p) Rx(r)`` and ``Motion`` a translation
``axis * q`` (prismatic) or a rotation by ``q`` about ``axis`` through the
frame's origin (revolute).  The tool frame is ``F_n * Trans(origin) * RPY(rpy)``.

:func:`equivalent_dh` turns any serial chain given by its joint axis lines
(:class:`JointLine`, from a stack or from a D-H table) into a D-H table of
either convention by the standard construction: ``z`` of the frame before
joint ``i`` on joint ``i``'s axis, ``x`` along the common normal of
successive axes (intersecting axes: the normal of their plane; parallel
axes: the perpendicular between them, along the previous ``x`` where it is
free), and a base and a tool transform for what D-H cannot say.  Everything
is exact sympy; the line geometry (directions) must be constant, positions
may depend on parameters linearly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import sympy

__all__ = [
    "JointLine",
    "DHTable",
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_matrix",
    "translation",
    "axis_rotation",
    "homogeneous",
    "inverse",
    "stack_lines",
    "dh_lines",
    "equivalent_dh",
    "dh_transform",
]


class StackError(ValueError):
    """A stack whose geometry the conversion cannot express (message names the stage)."""


# ---------------------------------------------------------------------------
# exact 4x4 transforms


def rot_x(t: sympy.Expr) -> sympy.Matrix:
    """4x4 rotation about x by *t* (rad)."""
    c, s = sympy.cos(t), sympy.sin(t)
    return sympy.Matrix([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def rot_y(t: sympy.Expr) -> sympy.Matrix:
    """4x4 rotation about y by *t* (rad)."""
    c, s = sympy.cos(t), sympy.sin(t)
    return sympy.Matrix([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


def rot_z(t: sympy.Expr) -> sympy.Matrix:
    """4x4 rotation about z by *t* (rad)."""
    c, s = sympy.cos(t), sympy.sin(t)
    return sympy.Matrix([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def translation(v: Sequence[sympy.Expr]) -> sympy.Matrix:
    """4x4 translation by the 3-vector *v* (m)."""
    return sympy.Matrix([[1, 0, 0, v[0]], [0, 1, 0, v[1]], [0, 0, 1, v[2]], [0, 0, 0, 1]])


def rpy_matrix(rpy: Sequence[sympy.Expr]) -> sympy.Matrix:
    """4x4 ``Rz(yaw) Ry(pitch) Rx(roll)`` of ``rpy = (roll, pitch, yaw)`` (rad), URDF's order."""
    return rot_z(rpy[2]) * rot_y(rpy[1]) * rot_x(rpy[0])


def axis_rotation(axis: Sequence[sympy.Expr], q: sympy.Expr) -> sympy.Matrix:
    """4x4 rotation by *q* about the unit vector *axis* through the origin (Rodrigues)."""
    x, y, z = axis
    c, s = sympy.cos(q), sympy.sin(q)
    v = 1 - c
    return sympy.Matrix(
        [
            [c + x * x * v, x * y * v - z * s, x * z * v + y * s, 0],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s, 0],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v, 0],
            [0, 0, 0, 1],
        ]
    )


def homogeneous(rotation: sympy.Matrix, position: Sequence[sympy.Expr]) -> sympy.Matrix:
    """4x4 transform from a 3x3 rotation and a 3-vector."""
    m = sympy.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = sympy.Matrix(list(position))
    return m


def inverse(t: sympy.Matrix) -> sympy.Matrix:
    """Inverse of a rigid 4x4 transform (``R^T``, ``-R^T p``)."""
    r = t[:3, :3].T
    return homogeneous(r, list(-r * t[:3, 3]))


def dh_transform(a: sympy.Expr, alpha: sympy.Expr, d: sympy.Expr, theta: sympy.Expr, convention: str) -> sympy.Matrix:
    """4x4 transform of one D-H row (``standard``: Rz Tz Tx Rx; ``modified``: Rx Tx Rz Tz)."""
    if convention == "standard":
        return rot_z(theta) * translation((0, 0, d)) * translation((a, 0, 0)) * rot_x(alpha)
    return rot_x(alpha) * translation((a, 0, 0)) * rot_z(theta) * translation((0, 0, d))


# ---------------------------------------------------------------------------
# exact simplification and zero tests

#: Digits of the numeric zero test of a constant.
_DIGITS = 60


def _const_zero(c: sympy.Expr) -> bool:
    if c == 0:
        return True
    value = sympy.N(c, _DIGITS)
    return bool(abs(value) < sympy.Float(10) ** (-(_DIGITS - 15)))


def simp(e: sympy.Expr) -> sympy.Expr:
    """Expand *e* and drop the coefficients that are exactly zero (a constant geometry)."""
    e = sympy.expand(sympy.sympify(e))
    if e.is_number:
        if _const_zero(e):
            return sympy.Integer(0)
        if sympy.count_ops(e) <= 40:
            s = sympy.simplify(e)
            return s if sympy.count_ops(s) <= sympy.count_ops(e) else e
        return e
    syms = sorted(e.free_symbols, key=lambda s: s.name)
    parts = sympy.collect(e, syms, evaluate=False)
    out = sympy.Integer(0)
    for mono, coeff in parts.items():
        if coeff.free_symbols:
            out += mono * coeff
        elif not _const_zero(coeff):
            out += mono * simp(coeff)
    return out


def _is_zero(e: sympy.Expr) -> bool:
    return simp(e) == 0


def _vec(v: Sequence[sympy.Expr]) -> sympy.Matrix:
    return sympy.Matrix([simp(x) for x in v])


def _dot(a: sympy.Matrix, b: sympy.Matrix) -> sympy.Expr:
    return simp((a.T * b)[0, 0])


def _cross(a: sympy.Matrix, b: sympy.Matrix) -> sympy.Matrix:
    return _vec(list(a.cross(b)))


def _unit(v: sympy.Matrix) -> sympy.Matrix:
    n = sympy.sqrt(simp(sum(x * x for x in v)))
    return _vec([x / n for x in v])


# ---------------------------------------------------------------------------
# joint lines


@dataclass(frozen=True)
class JointLine:
    """A joint axis of a chain at zero travel, in the chain's base (model) frame.

    Attributes
    ----------
    kind : {"prismatic", "revolute"}
        Joint kind.
    point : sympy.Matrix
        3 x 1 point on the axis, m (may depend on parameters).
    direction : sympy.Matrix
        3 x 1 unit direction of positive motion (constant).
    motion : sympy.Expr
        Travel along / angle about *direction* as a function of the joint
        variable, zero at zero travel (``q`` for a stack stage).
    frame : sympy.Matrix
        4 x 4 pose of the stage's own frame at zero travel (moves with the joint).
    """

    kind: str
    point: sympy.Matrix
    direction: sympy.Matrix
    motion: sympy.Expr
    frame: sympy.Matrix


def stack_lines(
    stages: Sequence[tuple[str, sympy.Symbol, Sequence[sympy.Expr], Sequence[sympy.Expr], Sequence[sympy.Expr]]],
    tool: sympy.Matrix,
) -> tuple[list[JointLine], sympy.Matrix]:
    """Joint lines of a stack and its tool frame at zero travel (base frame).

    Parameters
    ----------
    stages : sequence of (kind, variable symbol, origin, rpy, unit axis)
        One tuple per stage, base to top; origin in m, rpy in rad.
    tool : sympy.Matrix
        4 x 4 tool transform relative to the last stage's frame.

    Returns
    -------
    lines : list of JointLine
    tool_frame : sympy.Matrix
        4 x 4 pose of the tool frame at zero travel.
    """
    frame = sympy.eye(4)
    lines = []
    for kind, q, origin, rpy, axis in stages:
        frame = (frame * translation(origin) * rpy_matrix(rpy)).applyfunc(simp)
        direction = _vec(list(frame[:3, :3] * sympy.Matrix(list(axis))))
        lines.append(JointLine(kind, _vec(list(frame[:3, 3])), direction, q, frame))
    return lines, (frame * tool).applyfunc(simp)


def dh_lines(
    rows: Sequence[tuple[str, sympy.Symbol, sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr]],
    convention: str,
    base: sympy.Matrix,
    tool: sympy.Matrix,
) -> tuple[list[JointLine], sympy.Matrix]:
    """Joint lines of a D-H table at zero travel (in the frame *base* maps to).

    Parameters
    ----------
    rows : sequence of (kind, variable symbol, a, alpha, d, theta)
    convention : {"standard", "modified"}
    base, tool : sympy.Matrix
        4 x 4 base and tool transforms of the chain.
    """
    t = sympy.Matrix(base)
    lines = []
    for kind, q, a, alpha, d, theta in rows:
        own = d if kind == "prismatic" else theta
        at0 = {q: 0}
        motion = simp(own - own.xreplace(at0))
        a0, al0, d0, th0 = (x.xreplace(at0) for x in (a, alpha, d, theta))
        if convention == "standard":
            before = t  # the joint moves about / along z of the frame before the row
            t = (t * dh_transform(a0, al0, d0, th0, convention)).applyfunc(simp)
        else:
            before = (t * rot_x(al0) * translation((a0, 0, 0))).applyfunc(simp)
            t = (t * dh_transform(a0, al0, d0, th0, convention)).applyfunc(simp)
        lines.append(JointLine(kind, _vec(list(before[:3, 3])), _vec(list(before[:3, 2])), motion, t))
    return lines, (t * tool).applyfunc(simp)


# ---------------------------------------------------------------------------
# the construction


@dataclass(frozen=True)
class DHTable:
    """An equivalent D-H table of a chain.

    Attributes
    ----------
    convention : {"standard", "modified"}
    rows : tuple of (a, alpha, d, theta)
        One row per joint, sympy expressions in SI; the joint variable
        appears in ``theta`` (revolute) or ``d`` (prismatic) only.
    base : sympy.ImmutableMatrix
        4 x 4 pose of D-H frame 0 in the base frame.
    tool : sympy.ImmutableMatrix
        4 x 4 tool transform relative to the last D-H frame.
    stage_frames : tuple of sympy.ImmutableMatrix
        Per joint, the 4 x 4 pose of the stage's own frame relative to the D-H
        frame that moves with it (constant).
    """

    convention: str
    rows: tuple[tuple[sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr], ...]
    base: sympy.ImmutableMatrix
    tool: sympy.ImmutableMatrix
    stage_frames: tuple[sympy.ImmutableMatrix, ...]


def _frame(origin: sympy.Matrix, z: sympy.Matrix, x: sympy.Matrix) -> sympy.Matrix:
    y = _cross(z, x)
    return homogeneous(sympy.Matrix.hstack(x, y, z), list(origin))


def _perpendicular(z: sympy.Matrix) -> sympy.Matrix:
    """A constant unit vector perpendicular to *z* (the base x, y or z axis, projected)."""
    best = None
    for e in (sympy.Matrix([1, 0, 0]), sympy.Matrix([0, 1, 0]), sympy.Matrix([0, 0, 1])):
        p = _vec(list(e - _dot(e, z) * z))
        size = float(sympy.N(sum(x * x for x in p)))
        if best is None or size > best[0] + 1e-9:
            best = (size, p)
    return _unit(best[1])


def _normals(lines: Sequence[JointLine], names: Sequence[str]) -> list[tuple[sympy.Matrix, sympy.Matrix, sympy.Matrix]]:
    """Per pair of successive axes ``(i, i+1)``: (x, foot on axis i, foot on axis i+1).

    The x direction of the last pair (after the last axis) continues the one
    before (a free choice); the first axis' x is chosen by the pair it forms
    with the second.
    """
    out: list[tuple[sympy.Matrix, sympy.Matrix, sympy.Matrix]] = []
    n = len(lines)
    prev_x: sympy.Matrix | None = None
    prev_foot: sympy.Matrix | None = None
    pending: list[int] = []  # pairs whose x is free (coincident axes) until a later one fixes it
    for i in range(n - 1):
        p, z = lines[i].point, lines[i].direction
        p2, z2 = lines[i + 1].point, lines[i + 1].direction
        w = _vec(list(p2 - p))
        c = _cross(z, z2)
        if not all(_is_zero(x) for x in c):
            if any(x.free_symbols for x in c):  # pragma: no cover - directions are constant by validation
                raise StackError(f"the axes of {names[i]} and {names[i + 1]} depend on parameters")
            x = _unit(c)
            # feet: p + s z and p2 + t z2 with p2 + t z2 - (p + s z) = a x
            zz = _dot(z, z2)
            wz, wz2 = _dot(w, z), _dot(w, z2)
            det = simp(1 - zz * zz)
            s = simp((wz - zz * wz2) / det)
            t = simp((zz * wz - wz2) / det)
            foot1 = _vec(list(p + s * z))
            foot2 = _vec(list(p2 + t * z2))
        else:
            # parallel axes: the perpendicular from axis i to axis i+1; keep the previous x where it is free
            base_foot = prev_foot if prev_foot is not None else p
            base_foot = _vec(list(base_foot))
            perp = _vec(list(w - _dot(w, z) * z))
            ref_x = prev_x
            if ref_x is None:
                ref_x = _perpendicular(z)
            ref_y = _cross(z, ref_x)
            px, py = _dot(perp, ref_x), _dot(perp, ref_y)
            if _is_zero(py):
                x = ref_x
            elif _is_zero(px):
                x = ref_y
            elif not (px.free_symbols or py.free_symbols):
                x = _unit(perp)
            else:
                raise StackError(
                    f"the parallel axes of {names[i]} and {names[i + 1]} are offset in two directions that "
                    "depend on parameters: write the offset as numbers, or along one axis of the stage below"
                )
            # the common normal through the previous foot (d = 0 where the choice is free)
            foot1 = base_foot
            foot2 = _vec(list(foot1 + perp))
            if ref_x is not prev_x and _is_zero(px) and _is_zero(py):
                pending.append(i)
        out.append((x, foot1, foot2))
        prev_x, prev_foot = x, foot2
    return out


def equivalent_dh(lines: Sequence[JointLine], tool_frame: sympy.Matrix, convention: str, names: Sequence[str]) -> DHTable:
    """The D-H table (standard or modified) of a chain given by its joint lines.

    Parameters
    ----------
    lines : sequence of JointLine
        The joints at zero travel, in the chain's base frame.
    tool_frame : sympy.Matrix
        4 x 4 pose of the tool frame at zero travel.
    convention : {"standard", "modified"}
    names : sequence of str
        Stage names (for messages).

    Returns
    -------
    DHTable
        Rows, base and tool transforms whose product equals the chain at every
        configuration.

    Raises
    ------
    StackError
        When the offset between parallel axes depends on parameters in two
        directions (no single D-H row with constant x exists).
    """
    n = len(lines)
    normals = _normals(lines, names)
    last = lines[-1]
    if normals:
        x_last = normals[-1][0]
        x_last = _vec(list(x_last - _dot(x_last, last.direction) * last.direction))
        if all(_is_zero(v) for v in x_last):
            x_last = _perpendicular(last.direction)
        else:
            x_last = _unit(x_last)
        foot_last = normals[-1][2]
    else:
        x_last = _perpendicular(last.direction)
        foot_last = last.point
    rows: list[tuple[sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr]] = []
    stage_frames: list[sympy.ImmutableMatrix] = []
    if convention == "standard":
        # frame k (k = 0..n-1): z on axis k+1, x along normal (k, k+1) ... frame 0 takes the first normal
        frames = []
        first = lines[0]
        x0 = normals[0][0] if normals else x_last
        foot0 = normals[0][1] if normals else foot_last
        frames.append(_frame(foot0, first.direction, x0))
        for k in range(1, n):
            x, _, foot2 = normals[k - 1]
            frames.append(_frame(foot2, lines[k].direction, x))
        # frame n: z along the last axis, origin on it, x continuing (theta offset 0, d offset 0)
        frames.append(_frame(foot_last, last.direction, x_last))
        for k in range(n):
            rel = (inverse(frames[k]) * frames[k + 1]).applyfunc(simp)
            rows.append(_standard_row(rel, lines[k]))
        moving = frames[1:]
    else:
        # modified: frame k (k = 1..n) on axis k, x along normal (k, k+1); frame 0 = frame 1 at zero travel
        frames = []
        for k in range(n):
            if k < n - 1:
                x, foot1, _ = normals[k]
            else:
                x, foot1 = x_last, foot_last
            frames.append(_frame(foot1, lines[k].direction, x))
        frames.insert(0, frames[0])
        for k in range(n):
            rel = (inverse(frames[k]) * frames[k + 1]).applyfunc(simp)
            rows.append(_modified_row(rel, lines[k]))
        moving = frames[1:]
    for k in range(n):
        stage_frames.append(sympy.ImmutableMatrix((inverse(moving[k]) * lines[k].frame).applyfunc(simp)))
    base = sympy.ImmutableMatrix(frames[0])
    tool = sympy.ImmutableMatrix((inverse(frames[-1]) * tool_frame).applyfunc(simp))
    return DHTable(convention, tuple(rows), base, tool, tuple(stage_frames))


def _angle(s: sympy.Expr, c: sympy.Expr) -> sympy.Expr:
    s, c = simp(s), simp(c)
    if s == 0 and c == 0:  # pragma: no cover - a rotation matrix column is a unit vector
        return sympy.Integer(0)
    if s == 0:
        return sympy.Integer(0) if float(sympy.N(c)) > 0 else sympy.pi
    return simp(sympy.atan2(s, c))


def _standard_row(rel: sympy.Matrix, line: JointLine) -> tuple[sympy.Expr, ...]:
    # rel = Rz(theta) Tz(d) Tx(a) Rx(alpha)
    theta0 = _angle(rel[1, 0], rel[0, 0])
    alpha = _angle(rel[2, 1], rel[2, 2])
    d0 = simp(rel[2, 3])
    a = simp(rel[0, 3] * rel[0, 0] + rel[1, 3] * rel[1, 0])
    if line.kind == "revolute":
        return (a, alpha, d0, simp(theta0 + line.motion))
    return (a, alpha, simp(d0 + line.motion), theta0)


def _modified_row(rel: sympy.Matrix, line: JointLine) -> tuple[sympy.Expr, ...]:
    # rel = Rx(alpha) Tx(a) Rz(theta) Tz(d)
    alpha = _angle(-rel[1, 2], rel[2, 2])
    theta0 = _angle(-rel[0, 1], rel[0, 0])
    a = simp(rel[0, 3])
    d0 = simp(rel[1, 3] * rel[1, 2] + rel[2, 3] * rel[2, 2])
    if line.kind == "revolute":
        return (a, alpha, d0, simp(theta0 + line.motion))
    return (a, alpha, simp(d0 + line.motion), theta0)


# ---------------------------------------------------------------------------
# whole chains


def chain_lines(chain) -> tuple[list[JointLine], sympy.Matrix]:
    """Joint lines and tool frame of a validated chain at zero travel (model frame)."""
    rows = [(s.joint, s.symbol, s.a, s.alpha, s.d, s.theta) for s in chain.stages]
    return dh_lines(rows, chain.convention, sympy.Matrix(chain.base_transform), sympy.Matrix(chain.tool_transform))


def convert(chain, convention: str = "standard"):
    """The same chain as a D-H table of *convention*, with base and tool transforms.

    Parameters
    ----------
    chain : Chain
        Any validated chain (D-H or stack).
    convention : {"standard", "modified"}

    Returns
    -------
    Chain
        Same stages (names, variables, travels, repeatabilities), parameters,
        scenarios and ``base_rotation``; new D-H rows, ``base_transform`` and
        ``tool_transform``.  Its d, R, J equal the original's identically.
    """
    import dataclasses

    if convention not in ("standard", "modified"):
        raise ValueError(f"unknown convention {convention!r}")
    lines, tool_frame = chain_lines(chain)
    table = equivalent_dh(lines, tool_frame, convention, chain.stage_names)
    stages = tuple(
        dataclasses.replace(st, a=a, alpha=alpha, d=d, theta=theta) for st, (a, alpha, d, theta) in zip(chain.stages, table.rows)
    )
    frames = table.stage_frames
    if chain.stage_frames:
        frames = tuple(sympy.ImmutableMatrix((f * g).applyfunc(simp)) for f, g in zip(frames, chain.stage_frames))
    return dataclasses.replace(
        chain,
        stages=stages,
        convention=convention,
        base_transform=table.base,
        tool_transform=table.tool,
        stage_frames=frames,
        layout="dh",
    )
