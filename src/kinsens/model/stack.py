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
    "Link",
    "DHTable",
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_matrix",
    "translation",
    "axis_rotation",
    "homogeneous",
    "inverse",
    "stack_links",
    "dh_links",
    "convert",
    "rpy_of",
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
#: Largest operation count of a constant kept in closed form (see :func:`simp`).
MAX_CONSTANT_OPS = 40
#: Magnitude below which a constant counts as zero (constants carry 40 digits).
ZERO = sympy.Float(10) ** -30
#: Significant digits of a constant beyond :data:`MAX_CONSTANT_OPS` (an exact decimal rational).
CONSTANT_DIGITS = 40


def _const_zero(c: sympy.Expr) -> bool:
    if c == 0:
        return True
    value = sympy.N(c, _DIGITS)
    return bool(abs(value) < ZERO)


def _nice(c: sympy.Expr) -> bool:
    """Whether a constant stays in closed form: small, only rationals, pi and square roots."""
    if sympy.count_ops(c) > MAX_CONSTANT_OPS:
        return False
    for atom in c.atoms(sympy.Rational):
        if max(abs(atom.p), atom.q) > 10**15:
            return False
    for sub in sympy.preorder_traversal(c):
        if isinstance(sub, sympy.Function) or (sub.is_Pow and not (sub.exp.is_Rational and sub.exp.q in (1, 2))):
            return False
    return True


def simp(e: sympy.Expr) -> sympy.Expr:
    """Expand *e*, drop coefficients that are zero, keep constants compact.

    A constant coefficient that is not small closed form (see :func:`_nice`:
    e.g. the cosine of 0.4 rad about an oblique axis, whose exact form would
    grow through every later product) becomes the exact decimal rational of
    its first :data:`CONSTANT_DIGITS` significant digits.  Rationals, pi and
    square roots (the geometry of multiples of 15 degrees and integer axes)
    stay exact.
    """
    e = sympy.expand(sympy.sympify(e))
    if e.is_number:
        if _const_zero(e):
            return sympy.Integer(0)
        if e.is_Rational and max(abs(e.p), e.q) < 10 ** (CONSTANT_DIGITS + 5):
            return e
        if e == sympy.pi or _nice(e):
            return e
        return sympy.Rational(str(sympy.N(e, CONSTANT_DIGITS)))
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
# joints, each described in its own local frame


@dataclass(frozen=True)
class Link:
    """One joint of a serial chain, described locally.

    Frame ``P_k`` is fixed to the body below joint ``k`` and has the joint's
    axis through its origin.

    Attributes
    ----------
    kind : {"prismatic", "revolute"}
    place : sympy.Matrix
        4 x 4 pose of ``P_k`` in ``P_{k-1}`` at zero travel of joint ``k-1``
        (``P_0``: the chain's base frame).
    axis : sympy.Matrix
        3 x 1 unit direction of positive motion in ``P_k`` (constant).
    motion : sympy.Expr
        Travel along / angle about *axis* as a function of the joint
        variable, zero at zero travel.
    stage : sympy.Matrix
        4 x 4 pose of the stage's own frame in ``P_k`` at zero travel.
    """

    kind: str
    place: sympy.Matrix
    axis: sympy.Matrix
    motion: sympy.Expr
    stage: sympy.Matrix


def stack_links(
    stages: Sequence[tuple[str, sympy.Symbol, Sequence[sympy.Expr], Sequence[sympy.Expr], Sequence[sympy.Expr]]],
) -> list[Link]:
    """Links of a stack: per stage (kind, variable, origin, rpy, unit axis), base to top."""
    return [
        Link(kind, (translation(origin) * rpy_matrix(rpy)).applyfunc(simp), _vec(list(axis)), q, sympy.eye(4))
        for kind, q, origin, rpy, axis in stages
    ]


def dh_links(
    rows: Sequence[tuple[str, sympy.Symbol, sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr]],
    convention: str,
    base: sympy.Matrix,
    tool: sympy.Matrix,
) -> tuple[list[Link], sympy.Matrix]:
    """Links of a D-H table and the tool pose in the last link's frame.

    Parameters
    ----------
    rows : sequence of (kind, variable symbol, a, alpha, d, theta)
    convention : {"standard", "modified"}
    base, tool : sympy.Matrix
        4 x 4 base and tool transforms of the chain.
    """
    links: list[Link] = []
    carry = sympy.Matrix(base)  # from P_{k-1} to the frame where row k starts
    z = sympy.Matrix([0, 0, 1])
    for kind, q, a, alpha, d, theta in rows:
        own = d if kind == "prismatic" else theta
        at0 = {q: 0}
        motion = simp(own - own.xreplace(at0))
        a0, al0, d0, th0 = (simp(x.xreplace(at0)) for x in (a, alpha, d, theta))
        if convention == "standard":
            # the joint moves about / along z of the frame before the row
            links.append(Link(kind, carry.applyfunc(simp), z, motion, dh_transform(a0, al0, d0, th0, "standard").applyfunc(simp)))
            carry = dh_transform(a0, al0, d0, th0, "standard")
        else:
            place = (carry * rot_x(al0) * translation((a0, 0, 0))).applyfunc(simp)
            after = (rot_z(th0) * translation((0, 0, d0))).applyfunc(simp)
            links.append(Link(kind, place, z, motion, after))
            carry = after
    return links, (carry * sympy.Matrix(tool)).applyfunc(simp)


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
    """A constant unit vector perpendicular to *z* (a coordinate axis, projected)."""
    best = None
    for e in (sympy.Matrix([1, 0, 0]), sympy.Matrix([0, 1, 0]), sympy.Matrix([0, 0, 1])):
        p = _vec(list(e - _dot(e, z) * z))
        size = float(sympy.N(sum(x * x for x in p)))
        if best is None or size > best[0] + 1e-9:
            best = (size, p)
    return _unit(best[1])


def _along_one_direction(v: sympy.Matrix) -> sympy.Matrix | None:
    """A constant unit vector u with ``v = s u`` for a scalar expression s, if there is one."""
    syms = sorted(set().union(*(x.free_symbols for x in v)), key=lambda s: s.name)
    if not syms:
        return None if _is_zero(sum(x * x for x in v)) else _unit(v)
    parts = [sympy.collect(sympy.expand(x), syms, evaluate=False) for x in v]
    monomials = set().union(*(p.keys() for p in parts))
    direction = None
    for mono in sorted(monomials, key=sympy.default_sort_key):
        w = _vec([p.get(mono, 0) for p in parts])
        if any(x.free_symbols for x in w) or all(_is_zero(x) for x in w):
            if any(x.free_symbols for x in w):
                return None
            continue
        w = _unit(w)
        if direction is None:
            direction = w
        elif not all(_is_zero(x) for x in _cross(direction, w)):
            return None
    return direction


def _normal(
    p: sympy.Matrix, z: sympy.Matrix, p2: sympy.Matrix, z2: sympy.Matrix,
    prev_x: sympy.Matrix, prev_origin: sympy.Matrix, names: tuple[str, str],
) -> tuple[sympy.Matrix, sympy.Matrix, sympy.Matrix]:
    """The common normal from line (p, z) to line (p2, z2): (unit x, foot on the first, foot on the second).

    Where the normal is free (parallel axes: along the axis; coincident axes:
    also its direction) it goes through *prev_origin* and along *prev_x*.
    """
    w = _vec(list(p2 - p))
    c = _cross(z, z2)
    # parallel when the cross product's squared norm is zero (the test _unit's norm passes): axes
    # 1e-17 apart, as an angle written in decimals gives, count as parallel instead of dividing by 0
    if not _is_zero(sum(x * x for x in c)):
        x = _unit(c)
        zz = _dot(z, z2)
        wz, wz2 = _dot(w, z), _dot(w, z2)
        det = simp(1 - zz * zz)
        s = simp((wz - zz * wz2) / det)
        t = simp((zz * wz - wz2) / det)
        return x, _vec(list(p + s * z)), _vec(list(p2 + t * z2))
    # parallel axes
    foot1 = prev_origin
    wq = _vec(list(p2 - foot1))
    perp = _vec(list(wq - _dot(wq, z) * z))
    if all(_is_zero(v) for v in perp):
        return prev_x, foot1, foot1
    ref_y = _cross(z, prev_x)
    px, py = _dot(perp, prev_x), _dot(perp, ref_y)
    if _is_zero(py):
        x = prev_x
    elif _is_zero(px):
        x = ref_y
    else:
        x = _along_one_direction(perp)
        if x is None:
            raise StackError(
                f"the parallel axes of {names[0]} and {names[1]} are offset in two directions that "
                "depend on parameters: write the offset as numbers, or along one direction"
            )
    return x, foot1, _vec(list(foot1 + perp))


def equivalent_dh(links: Sequence[Link], tool: sympy.Matrix, convention: str, names: Sequence[str]) -> DHTable:
    """The D-H table (standard or modified) of a chain given by its links.

    Parameters
    ----------
    links : sequence of Link
        The joints, each in its own frame ``P_k``.
    tool : sympy.Matrix
        4 x 4 tool pose in ``P_n`` at zero travel.
    convention : {"standard", "modified"}
    names : sequence of str
        Stage names (for messages).

    Returns
    -------
    DHTable
        Rows, base and tool transforms whose product equals the chain at
        every configuration.

    Raises
    ------
    StackError
        When the offset between parallel axes depends on parameters in two
        independent directions (no D-H row with a constant x exists).
    """
    n = len(links)
    origin3 = sympy.zeros(3, 1)
    # D-H frames in the local frames: before[k] = the frame before row k (in P_k), after[k] = after it (in P_k)
    first = links[0]
    prev_x = _perpendicular(first.axis)
    prev_origin = origin3
    normals = []  # per k < n-1: (x, foot on axis k, foot on axis k+1), in P_k
    for k in range(n - 1):
        nxt = links[k + 1]
        p2 = _vec(list(nxt.place[:3, 3]))
        z2 = _vec(list(nxt.place[:3, :3] * nxt.axis))
        x, f1, f2 = _normal(origin3, links[k].axis, p2, z2, prev_x, prev_origin, (names[k], names[k + 1]))
        normals.append((x, f1, f2))
        back = inverse(nxt.place).applyfunc(simp)
        prev_x = _vec(list(back[:3, :3] * x))
        prev_origin = _vec(list((back * sympy.Matrix([*f2, 1]))[:3, 0]))
    # the last axis: x continues the previous normal, the origin stays where it ended (offsets 0)
    last_x, last_origin = prev_x, prev_origin
    if n == 1:
        last_x, last_origin = _perpendicular(first.axis), origin3
    rows: list[tuple[sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr]] = []
    moving: list[sympy.Matrix] = []  # the D-H frame moving with joint k, in P_k
    if convention == "standard":
        # frame k-1 (z on axis k) in P_k; frame 0 takes the first normal's x and foot
        if normals:
            start = _frame(normals[0][1], first.axis, normals[0][0])
        else:
            start = _frame(last_origin, first.axis, last_x)
        base = (sympy.Matrix(first.place) * start).applyfunc(simp)
        before = start
        for k in range(n):
            if k < n - 1:
                x, _, f2 = normals[k]
                z2 = _vec(list(links[k + 1].place[:3, :3] * links[k + 1].axis))
                after = _frame(f2, z2, x)  # frame k: z on axis k+1, in P_k
            else:
                after = _frame(_vec(list(before[:3, 3])), links[k].axis, _vec(list(before[:3, 0])))
            rel = (inverse(before) * after).applyfunc(simp)
            rows.append(_standard_row(rel, links[k]))
            moving.append(after)
            if k < n - 1:
                before = (inverse(links[k + 1].place) * after).applyfunc(simp)
    else:
        # frame k (z on axis k, x along normal (k, k+1), origin its foot) in P_k; frame 0 = frame 1 at zero
        frames = []
        for k in range(n):
            if k < n - 1:
                x, f1, _ = normals[k]
            else:
                x, f1 = last_x, last_origin
            frames.append(_frame(f1, links[k].axis, x))
        base = (sympy.Matrix(first.place) * frames[0]).applyfunc(simp)
        before = frames[0]
        for k in range(n):
            rel = (inverse(before) * frames[k]).applyfunc(simp)
            rows.append(_modified_row(rel, links[k]))
            moving.append(frames[k])
            if k < n - 1:
                before = (inverse(links[k + 1].place) * frames[k]).applyfunc(simp)
    stage_frames = tuple(
        sympy.ImmutableMatrix((inverse(m) * link.stage).applyfunc(simp)) for m, link in zip(moving, links)
    )
    tool_t = sympy.ImmutableMatrix((inverse(moving[-1]) * sympy.Matrix(tool)).applyfunc(simp))
    return DHTable(convention, tuple(rows), sympy.ImmutableMatrix(base), tool_t, stage_frames)


def _angle(s: sympy.Expr, c: sympy.Expr) -> sympy.Expr:
    s, c = simp(s), simp(c)
    if s == 0:
        return sympy.Integer(0) if float(sympy.N(c)) > 0 else sympy.pi
    if c == 0:
        return sympy.pi / 2 if float(sympy.N(s)) > 0 else -sympy.pi / 2
    return simp(sympy.atan2(s, c))


def _standard_row(rel: sympy.Matrix, link: Link) -> tuple[sympy.Expr, ...]:
    # rel = Rz(theta) Tz(d) Tx(a) Rx(alpha)
    theta0 = _angle(rel[1, 0], rel[0, 0])
    alpha = _angle(rel[2, 1], rel[2, 2])
    d0 = simp(rel[2, 3])
    a = simp(rel[0, 3] * rel[0, 0] + rel[1, 3] * rel[1, 0])
    if link.kind == "revolute":
        return (a, alpha, d0, simp(theta0 + link.motion))
    return (a, alpha, simp(d0 + link.motion), theta0)


def _modified_row(rel: sympy.Matrix, link: Link) -> tuple[sympy.Expr, ...]:
    # rel = Rx(alpha) Tx(a) Rz(theta) Tz(d)
    alpha = _angle(-rel[1, 2], rel[2, 2])
    theta0 = _angle(-rel[0, 1], rel[0, 0])
    a = simp(rel[0, 3])
    d0 = simp(rel[1, 3] * rel[1, 2] + rel[2, 3] * rel[2, 2])
    if link.kind == "revolute":
        return (a, alpha, d0, simp(theta0 + link.motion))
    return (a, alpha, simp(d0 + link.motion), theta0)


# ---------------------------------------------------------------------------
# whole chains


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
    rows = [(s.joint, s.symbol, s.a, s.alpha, s.d, s.theta) for s in chain.stages]
    links, tool = dh_links(rows, chain.convention, sympy.Matrix(chain.base_transform), sympy.Matrix(chain.tool_transform))
    table = equivalent_dh(links, tool, convention, chain.stage_names)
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


def rpy_of(rotation: sympy.Matrix) -> tuple[sympy.Expr, sympy.Expr, sympy.Expr]:
    """``(roll, pitch, yaw)`` with ``Rz(yaw) Ry(pitch) Rx(roll) = rotation`` (URDF order), exact.

    At pitch = +-pi/2 (gimbal lock) the roll is set to 0.
    """
    r = sympy.Matrix(rotation).applyfunc(simp)
    cp2 = simp(r[0, 0] ** 2 + r[1, 0] ** 2)
    if _const_zero(cp2):
        pitch = sympy.pi / 2 if float(sympy.N(-r[2, 0])) > 0 else -sympy.pi / 2
        return sympy.Integer(0), pitch, _angle(-r[0, 1], r[1, 1])
    pitch = simp(sympy.atan2(-r[2, 0], sympy.sqrt(cp2)))
    return _angle(r[2, 1], r[2, 2]), pitch, _angle(r[1, 0], r[0, 0])
