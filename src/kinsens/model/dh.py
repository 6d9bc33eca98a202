"""D-H tables: the reader of D-H rows into the one kinematic form, and the writer of an equivalent table.

The one form (:class:`kinsens.model.chain.Stage`) places each stage by a
constant transform from the frame below, then moves it along or about a unit
axis of that frame.  A D-H row is one way of writing it:

* standard ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``: the stage's frame is the frame
  after ``Rz(theta) Tz(d)``; the row's ``Tx(a) Rx(alpha)`` starts the next
  stage's placement (or the tool's);
* modified ``Rx(alpha) Tx(a) Rz(theta) Tz(d)``: the stage's frame is frame ``i``.

:func:`rows_to_stages` reads rows into placements and motions.  The writer,
:func:`equivalent_dh`, goes the other way by the standard construction: ``z``
of the frame before joint ``i`` on joint ``i``'s axis, ``x`` along the common
normal of successive axes (intersecting axes: the normal of their plane;
parallel axes: the perpendicular between them, along the previous ``x`` where
it is free), and a base and a tool transform for what D-H cannot say.  Axes
that are nearly but not exactly parallel put the common normal far away: the
writer refuses them (:class:`StackError`) rather than write a table whose
offsets are ill-conditioned.  Nothing on the computation path reads a D-H table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import sympy

from kinsens.model.transforms import (
    dh_joint,
    dh_link,
    homogeneous,
    inverse,
    is_const_zero,
    is_negligible,
    joint_transform,
    simp,
)

__all__ = [
    "Link",
    "DHTable",
    "StackError",
    "rows_to_stages",
    "chain_links",
    "dh_table",
    "rpy_of",
    "equivalent_dh",
    "MAX_DH_OFFSET",
    "error_offsets",
    "pose_difference",
]


class StackError(ValueError):
    """A stack whose geometry the conversion cannot express (message names the stage)."""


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


def rows_to_stages(
    rows: Sequence[tuple[str, sympy.Symbol, sympy.Expr, sympy.Expr, sympy.Expr, sympy.Expr]],
    convention: str,
    tool: sympy.Matrix,
) -> tuple[list[tuple[sympy.Matrix, sympy.Expr]], sympy.Matrix]:
    """The one form of a D-H table: per row its placement and motion, and the tool transform.

    Parameters
    ----------
    rows : sequence of (kind, variable symbol, a, alpha, d, theta)
        SI expressions; the variable appears in ``theta`` (revolute) or ``d`` (prismatic) only.
    convention : {"standard", "modified"}
    tool : sympy.Matrix
        4 x 4 ``[tool]`` transform after the last D-H frame.

    Returns
    -------
    stages : list of (placement, motion)
        ``placement`` the exact 4 x 4 transform from the frame below (the
        previous stage's frame; the chain's base for the first) to the joint's
        frame before its motion, ``motion`` the row's ``theta`` (revolute) or
        ``d`` (prismatic); the joint moves about or along that frame's z.
        Standard rows: ``Tx(a_{i-1}) Rx(alpha_{i-1})`` of the row below, then
        ``Tz(d)`` (revolute; it commutes with ``Rz(theta)``) or ``Rz(theta)``
        (prismatic).  Modified rows: ``Rx(alpha) Tx(a)``, then the same.
    tool : sympy.Matrix
        The tool transform from the last stage's frame (standard rows: the last
        row's ``Tx(a) Rx(alpha)`` times ``[tool]``).
    """
    out: list[tuple[sympy.Matrix, sympy.Expr]] = []
    carry = sympy.eye(4)
    for kind, _q, a, alpha, d, theta in rows:
        # the joint factor without its motion: Tz(d) (revolute) or Rz(theta) (prismatic)
        rest = dh_joint(0, d) if kind == "revolute" else dh_joint(theta, 0)
        motion = theta if kind == "revolute" else d
        if convention == "standard":
            out.append((carry * rest, motion))
            carry = dh_link(a, alpha)
        else:
            out.append((dh_link(a, alpha) * rest, motion))
    return out, carry * sympy.Matrix(tool)


def chain_links(chain: Any) -> tuple[list[Link], sympy.Matrix]:
    """The links of a chain in the one form, and the tool pose in the last link's frame.

    Link ``k``'s frame ``P_k`` is stage ``k``'s placement moved by its motion at
    zero travel (the base transform folded into the first); its stage frame is
    ``P_k`` itself, where the one form's stage frame is.
    """
    links: list[Link] = []
    for k, st in enumerate(chain.stages):
        q = st.symbol
        m0 = simp(st.motion.xreplace({q: 0}))
        place = sympy.Matrix(st.placement) * joint_transform(st.joint, st.axis, m0)
        if k == 0:
            place = sympy.Matrix(chain.base_transform) * place
        links.append(Link(st.joint, place.applyfunc(simp), _vec(list(st.axis)), simp(st.motion - m0), sympy.eye(4)))
    return links, sympy.Matrix(chain.tool_transform).applyfunc(simp)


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
        return None if is_negligible(sum(x * x for x in v)) else _unit(v)
    parts = [sympy.collect(sympy.expand(x), syms, evaluate=False) for x in v]
    monomials = set().union(*(p.keys() for p in parts))
    direction = None
    for mono in sorted(monomials, key=sympy.default_sort_key):
        w = _vec([p.get(mono, 0) for p in parts])
        if any(x.free_symbols for x in w) or all(is_negligible(x) for x in w):
            if any(x.free_symbols for x in w):
                return None
            continue
        w = _unit(w)
        if direction is None:
            direction = w
        elif not all(is_negligible(x) for x in _cross(direction, w)):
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
    if not is_negligible(sum(x * x for x in c)):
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
    if all(is_negligible(v) for v in perp):
        return prev_x, foot1, foot1
    ref_y = _cross(z, prev_x)
    px, py = _dot(perp, prev_x), _dot(perp, ref_y)
    if is_negligible(py):
        x = prev_x
    elif is_negligible(px):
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


#: Largest |a| or |d| (m) of a written D-H row at the parameter values: past it the common normal of
#: two axes is so far away (nearly parallel axes) that the table would be ill-conditioned.
MAX_DH_OFFSET = 1e3


def dh_table(chain: Any, convention: str = "standard") -> DHTable:
    """An equivalent D-H table of *chain* (any reader's), by common normals.

    Parameters
    ----------
    chain : Chain
    convention : {"standard", "modified"}

    Returns
    -------
    DHTable
        Rows, base and tool whose product equals the chain at every
        configuration, and per stage the pose of its error frame in the D-H
        frame that moves with it.

    Raises
    ------
    StackError
        When D-H cannot hold the chain: nearly parallel axes (a common normal
        more than :data:`MAX_DH_OFFSET` away), or parallel axes offset in two
        parameter-dependent directions.
    """
    if convention not in ("standard", "modified"):
        raise ValueError(f"unknown convention {convention!r}")
    links, tool = chain_links(chain)
    table = equivalent_dh(links, tool, convention, chain.stage_names)
    env = chain.exact_values()
    for i, (row, st) in enumerate(zip(table.rows, chain.stages)):
        for key, value in zip(("a", "d"), (row[0], row[2])):
            at = value.xreplace(env).xreplace({st.symbol: 0})
            try:
                size = abs(float(sympy.N(at, 30)))
            except (TypeError, ValueError):
                continue
            if size > MAX_DH_OFFSET:
                j = max(i - 1, 0) if key == "d" else i
                pair = f"{chain.stages[j].name} and {chain.stages[min(j + 1, chain.n - 1)].name}"
                raise StackError(
                    f"stage {st.name}: D-H {key} = {size:.4g} m: the axes of {pair} are nearly parallel, so their "
                    f"common normal is far away and a D-H table cannot hold this chain well (its offsets would "
                    f"exceed {MAX_DH_OFFSET:g} m); keep the chain as a stack"
                )
    return table


def error_offsets(table: DHTable) -> tuple[sympy.Matrix, ...]:
    """Per stage, the pose of the one form's stage frame in the written row's error frame (4 x 4, exact).

    A D-H chain file's errors act in the row's joint frame: after
    ``Rz(theta) Tz(d)`` (standard), frame ``i`` (modified).  The identity when
    the two frames coincide; a pure translation ``o`` keeps the errors with
    the pivot moved by ``o``.
    """
    out = []
    for (a, alpha, _d, _theta), frame in zip(table.rows, table.stage_frames):
        rest = dh_link(a, alpha) if table.convention == "standard" else sympy.eye(4)
        out.append((rest * sympy.Matrix(frame)).applyfunc(simp))
    return tuple(out)


def pose_difference(first: Any, second: Any, configurations: Sequence[Sequence[float]]) -> float:
    """Largest entry of ``|T_1(q) - T_2(q)|`` (tool poses in the base frames, m and unitless) over *configurations*.

    Evaluated with 30 significant digits from the one form's exact products:
    the check that a written table reproduces its chain.
    """
    worst = 0.0
    for q in configurations:
        poses = []
        for chain in (first, second):
            env = chain.exact_values()
            env.update({st.symbol: sympy.Rational(repr(float(v))) for st, v in zip(chain.stages, q)})
            def value(m: Any) -> sympy.Matrix:  # each factor at the values first: no symbolic product
                return sympy.Matrix(m).xreplace(env).evalf(30)

            t = sympy.eye(4)
            t[:3, :3] = sympy.Matrix([[sympy.nsimplify(x) for x in row] for row in chain.base_rotation])
            t = value(t * sympy.Matrix(chain.base_transform))
            for st in chain.stages:
                t = t * value(st.placement) * value(joint_transform(st.joint, st.axis, st.motion))
            poses.append(t * value(chain.tool_transform))
        worst = max(worst, max(abs(float(x)) for x in (poses[0] - poses[1])))
    return worst


def rpy_of(rotation: sympy.Matrix) -> tuple[sympy.Expr, sympy.Expr, sympy.Expr]:
    """``(roll, pitch, yaw)`` with ``Rz(yaw) Ry(pitch) Rx(roll) = rotation`` (URDF order), exact.

    At pitch = +-pi/2 (gimbal lock) the roll is set to 0.
    """
    r = sympy.Matrix(rotation).applyfunc(simp)
    cp2 = simp(r[0, 0] ** 2 + r[1, 0] ** 2)
    if is_const_zero(cp2):
        pitch = sympy.pi / 2 if float(sympy.N(-r[2, 0])) > 0 else -sympy.pi / 2
        return sympy.Integer(0), pitch, _angle(-r[0, 1], r[1, 1])
    pitch = simp(sympy.atan2(-r[2, 0], sympy.sqrt(cp2)))
    return _angle(r[2, 1], r[2, 2]), pitch, _angle(r[1, 0], r[0, 0])
