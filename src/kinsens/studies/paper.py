"""The source paper's equations, and the symbolic comparison with kinsens' derivation.

The paper ("Kinematic analysis of a 5-DOF positioner for precision additive
manufacturing") prints the forward kinematics (Eq. 1 position, Eq. 2
orientation), the base rotation (Eq. 3) and the Jacobian (Eq. 4) of its main
arrangement PPPP-Rt-Rz, and the D-H table (Table 2) they were derived from.
They are transcribed here as sympy matrices, the one place those printed
expressions live, and :func:`check_paper` compares them with :func:`derive`
of the built-in chain symbolically (the difference is simplified; nothing is
sampled).  Every status is the outcome of a comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import sympy

from kinsens.core.errors import ChainError, UsageError
from kinsens.model.chain import Chain, chain_from_rows, load_chain, load_dh_rows
from kinsens.model.expr import symbol
from kinsens.model.symbolic import derive, vee
from kinsens.model.transforms import is_zero_by_simplification

__all__ = ["paper_equations", "table2_printed_chain", "check_paper", "Check"]

Status = Literal["match", "match-up-to-signs", "differs"]

CHAIN = "PPPP-Rt-Rz"


def _syms() -> dict[str, sympy.Symbol]:
    return {n: symbol(n) for n in ("d_x1", "d_y", "d_x2", "d_z", "theta_t", "theta_z", "l1", "l2")}


def paper_equations() -> dict[str, sympy.ImmutableMatrix]:
    """The paper's Eqs. 1-4 for PPPP-Rt-Rz, transcribed (D-H frame 0, variables in stage order).

    Returns
    -------
    dict
        ``eq1`` (3x1 position), ``eq2`` (3x3 orientation), ``eq3`` (3x3
        rotation from frame 0 to the base frame), ``eq4_v`` and ``eq4_w``
        (3x6 halves of the Jacobian, columns d_x1, d_y, d_x2, d_z, theta_t,
        theta_z).  The paper writes d_x for both x stages; they are d_x1 (coarse)
        and d_x2 (fine) here.
    """
    s = _syms()
    tt, tz, l1, l2 = s["theta_t"], s["theta_z"], s["l1"], s["l2"]
    c, sn = sympy.cos, sympy.sin
    eq1 = sympy.ImmutableMatrix([s["d_z"] + l1 + l2 * c(tt), s["d_y"], s["d_x1"] + s["d_x2"] - l2 * sn(tt)])
    eq2 = sympy.ImmutableMatrix(
        [
            [-c(tz) * sn(tt), sn(tz) * sn(tt), -c(tt)],
            [sn(tz), c(tz), 0],
            [c(tz) * c(tt), -sn(tz) * c(tt), -sn(tt)],
        ]
    )
    eq3 = sympy.ImmutableMatrix([[0, 0, 1], [0, -1, 0], [1, 0, 0]])
    eq4_v = sympy.ImmutableMatrix(
        [
            [0, 0, 0, 1, -l2 * sn(tt), 0],
            [0, 1, 0, 0, 0, 0],
            [1, 0, 1, 0, -l2 * c(tt), 0],
        ]
    )
    eq4_w = sympy.ImmutableMatrix(
        [
            [0, 0, 0, 0, 0, c(tt)],
            [0, 0, 0, 0, -1, 0],
            [0, 0, 0, 0, 0, -sn(tt)],
        ]
    )
    return {"eq1": eq1, "eq2": eq2, "eq3": eq3, "eq4_v": eq4_v, "eq4_w": eq4_w}


#: Table 2 of the paper for PPPP-Rt-Rz exactly as printed: (a, alpha, d, theta) per link.
TABLE2_PRINTED: tuple[tuple[str, str, str, str], ...] = (
    ("0", "pi/2", "d_x1", "pi"),
    ("0", "3*pi/2", "d_y", "0"),
    ("0", "pi/2", "d_x2", "pi/2"),
    ("0", "pi", "-(l1 + d_z)", "pi/2"),
    ("0", "3*pi/2", "0", "-theta_t"),
    ("0", "0", "l2", "-theta_z"),
)


def table2_printed_chain(reference: Chain) -> Chain:
    """PPPP-Rt-Rz built from Table 2 exactly as printed (stages, travels, parameters of *reference*)."""
    rows = []
    for stage, (a, alpha, d, theta) in zip(reference.stages, TABLE2_PRINTED, strict=True):
        lo, hi = stage.range
        unit = "m" if stage.joint == "prismatic" else "rad"
        rows.append(
            {
                "name": stage.name,
                "joint": stage.joint,
                "variable": stage.variable,
                "a": a,
                "alpha": alpha,
                "d": d,
                "theta": theta,
                "range": [f"{lo!r} {unit}", f"{hi!r} {unit}"],
                "repeatability": f"{stage.repeatability!r} {unit}",
            }
        )
    params = {k: f"{v!r} m" for k, v in reference.parameters.items()}
    return chain_from_rows("PPPP-Rt-Rz-table2-printed", rows, parameters=params)


def _printed_rows(printed: Chain) -> tuple[tuple[sympy.Expr, ...], ...]:
    """Table 2's rows as printed, parsed with the chain's parameters and variables (exact)."""
    from kinsens.model.expr import parse_expression

    names = set(printed.parameters)
    return tuple(
        tuple(parse_expression(text, names | {st.variable}) for text in row)
        for st, row in zip(printed.stages, TABLE2_PRINTED, strict=True)
    )


@dataclass(frozen=True)
class Check:
    """Outcome of one comparison."""

    status: Status
    detail: str

    def as_dict(self) -> dict[str, str]:
        return {"status": self.status, "detail": self.detail}


def _is_zero(m: sympy.MatrixBase) -> bool:
    """Whether every entry of *m* is proven zero by ``sympy.simplify`` (no size cap)."""
    return all(is_zero_by_simplification(e, max_ops=None) for e in m)


def _fmt(m: sympy.MatrixBase) -> str:
    if m.shape[1] == 1:
        return "[" + ", ".join(sympy.sstr(e) for e in m) + "]"
    return "[" + "; ".join(", ".join(sympy.sstr(e) for e in m.row(i)) for i in range(m.rows)) + "]"


def _column_signs(paper: sympy.MatrixBase, ours: sympy.MatrixBase) -> list[int] | None:
    """Per column +1/-1 if the column of *paper* equals +/- ours (0 for zero columns), else None."""
    signs = []
    for j in range(paper.cols):
        p, o = paper.col(j), ours.col(j)
        if _is_zero(p - o):
            signs.append(1 if not _is_zero(o) else 0)
        elif _is_zero(p + o):
            signs.append(-1)
        else:
            return None
    return signs


def _compare_position(paper: sympy.MatrixBase, ours: sympy.MatrixBase, what: str) -> Check:
    diff = (paper - ours).applyfunc(sympy.simplify)
    if _is_zero(diff):
        return Check("match", f"{what} equals the derived position d = {_fmt(ours)} identically.")
    return Check("differs", f"{what} is {_fmt(paper)}, the derivation gives {_fmt(ours)}; difference {_fmt(diff)}.")


def _axis_rotations() -> list[sympy.ImmutableMatrix]:
    """The 24 proper rotations that map coordinate axes onto coordinate axes."""
    import itertools

    result = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = sympy.zeros(3, 3)
            for row, (col, sg) in enumerate(zip(perm, signs)):
                m[row, col] = sg
            if m.det() == 1:
                result.append(sympy.ImmutableMatrix(m))
    return result


def _constant_frame_changes(
    r_paper: sympy.MatrixBase, r_ours: sympy.MatrixBase, angles: tuple[sympy.Symbol, ...]
) -> list[tuple[sympy.ImmutableMatrix, sympy.ImmutableMatrix]]:
    """Axis-aligned rotations A, B with ``r_paper == A r_ours B`` identically (proven symbolically).

    Candidates are screened at two sample configurations, then confirmed by
    simplifying ``A r_ours B - r_paper`` to zero.
    """
    samples = [{a: sympy.Rational(k + 2, 7) * (i + 1) for i, a in enumerate(angles)} for k in range(2)]
    found = []
    for a in _axis_rotations():
        b = (r_ours.T * a.T * r_paper).subs(samples[0]).evalf()
        b_exact = sympy.ImmutableMatrix(b.applyfunc(lambda x: sympy.Integer(round(float(x)))))
        if any(abs(float(x) - float(y)) > 1e-9 for x, y in zip(b, b_exact)):
            continue
        check = (a * r_ours * b_exact - r_paper).subs(samples[1]).evalf()
        if any(abs(float(x)) > 1e-9 for x in check):
            continue
        if _is_zero(a * r_ours * b_exact - r_paper):
            found.append((a, b_exact))
    found.sort(key=lambda ab: ab[0] != sympy.eye(3))
    return found


def check_paper(chain: Chain | None = None) -> dict[str, Any]:
    """Compare the derivation of PPPP-Rt-Rz with the paper's Eqs. 1-4 and Table 2.

    Parameters
    ----------
    chain : Chain, optional
        The chain to compare (default: the built-in PPPP-Rt-Rz).

    Returns
    -------
    dict
        ``{"chain": name, "checks": {"eq1", "eq2", "eq3", "eq4_v", "eq4_w",
        "table2_printed"}}``, each ``{"status": "match" | "match-up-to-signs" |
        "differs", "detail": sentence}``.
    """
    chain = chain or load_chain(CHAIN)
    model = derive(chain)
    eqs = paper_equations()
    s = _syms()
    q = sympy.Matrix([s[v] for v in ("d_x1", "d_y", "d_x2", "d_z", "theta_t", "theta_z")])
    checks: dict[str, Check] = {}

    checks["eq1"] = _compare_position(eqs["eq1"], model.position, "Eq. 1")

    # Eq. 2: equal? orthogonal? reachable by constant base/tool rotations?
    r_paper, r_ours = eqs["eq2"], model.rotation
    if _is_zero(r_paper - r_ours):
        checks["eq2"] = Check("match", "Eq. 2 equals the derived orientation identically.")
    else:
        orthogonal = _is_zero(r_paper.T * r_paper - sympy.eye(3))
        det = sympy.simplify(r_paper.det())
        # the angular velocity Eq. 2 implies, against the paper's own Eq. 4 J_w
        omega = [vee((r_paper.diff(s[v]) * r_paper.T).applyfunc(sympy.simplify)) for v in ("theta_t", "theta_z")]
        jw4 = eqs["eq4_w"]
        consistent_w = all(_is_zero(w - jw4.col(j)) or _is_zero(w + jw4.col(j)) for w, j in zip(omega, (4, 5)))
        axis = model.jacobian_w.col(5)
        col3 = r_paper.col(2)
        along = _is_zero(col3 - axis) or _is_zero(col3 + axis)
        frames = _constant_frame_changes(r_paper, r_ours, (s["theta_t"], s["theta_z"]))
        parts = [
            f"Eq. 2 is {_fmt(r_paper)}, the derivation gives {_fmt(r_ours)}.",
            f"Eq. 2 is {'' if orthogonal else 'not '}orthogonal (det {sympy.sstr(det)}).",
            f"Its third column {_fmt(col3)} is {'' if along else 'not '}along the rotation stage's axis "
            f"{_fmt(axis)} implied by Eq. 1 and Eq. 4.",
            f"The angular velocity it implies, columns {_fmt(omega[0])} (theta_t) and {_fmt(omega[1])} (theta_z), "
            f"{'agrees' if consistent_w else 'disagrees'} with Eq. 4's J_w up to sign.",
        ]
        tool_only = [b for a, b in frames if a == sympy.eye(3)]
        if tool_only:
            parts.append(f"It is the derived orientation with a constant tool frame change {_fmt(tool_only[0])}.")
        elif frames:
            a, b = frames[0]
            parts.append(
                "No constant change of tool frame alone maps the derived orientation onto it; it equals "
                f"A R B with A = {_fmt(a)}, B = {_fmt(b)}, i.e. it is expressed in a base frame other than "
                "the one of Eq. 1 and Eq. 4 (in which Eq. 1 would read "
                f"{_fmt(a * eqs['eq1'])})."
            )
        else:
            parts.append("No constant change of base or tool frame (among the 24 axis-aligned rotations) maps the derived orientation onto it.")
        checks["eq2"] = Check("differs", " ".join(parts))

    base = sympy.ImmutableMatrix([[sympy.nsimplify(x) for x in row] for row in chain.base_rotation])
    if _is_zero(base - eqs["eq3"]):
        det3 = eqs["eq3"].det()
        checks["eq3"] = Check(
            "match",
            f"The chain's base_rotation equals Eq. 3 {_fmt(eqs['eq3'])}, a proper rotation (det {det3}); "
            f"in the base frame the position is {_fmt(model.in_base().position)}.",
        )
    else:
        checks["eq3"] = Check("differs", f"The chain's base_rotation {_fmt(base)} is not Eq. 3 {_fmt(eqs['eq3'])}.")

    jv_paper = eqs["eq4_v"]
    jv_of_eq1 = eqs["eq1"].jacobian(q)
    consistent = _is_zero(jv_of_eq1 - jv_paper)
    if _is_zero(jv_paper - model.jacobian_v):
        checks["eq4_v"] = Check(
            "match",
            "Eq. 4's J_v equals the derived d(position)/dq identically"
            + ("; it is also exactly the derivative of Eq. 1." if consistent else ", but it is not the derivative of Eq. 1."),
        )
    else:
        signs = _column_signs(jv_paper, model.jacobian_v)
        status: Status = "match-up-to-signs" if signs else "differs"
        checks["eq4_v"] = Check(status, f"Eq. 4's J_v is {_fmt(jv_paper)}, the derivation gives {_fmt(model.jacobian_v)}.")

    jw_paper = eqs["eq4_w"]
    if _is_zero(jw_paper - model.jacobian_w):
        checks["eq4_w"] = Check("match", "Eq. 4's J_w equals the derived vee(dR/dq R^T) identically.")
    else:
        signs = _column_signs(jw_paper, model.jacobian_w)
        if signs is not None:
            flipped = [chain.stages[j].name for j, sg in enumerate(signs) if sg == -1]
            angles = {st.name: sympy.sstr(st.motion) for st in chain.stages if st.joint == "revolute"}
            checks["eq4_w"] = Check(
                "match-up-to-signs",
                f"Eq. 4's J_w equals the derived J_w = vee(dR/dq R^T) up to the sign of the columns of {', '.join(flipped)}: "
                "the paper differentiates with respect to the D-H angles ("
                + ", ".join(f"theta = {angles[n]}" for n in flipped)
                + "), not the stage variables. Sensitivity indices do not depend on column signs.",
            )
        else:
            checks["eq4_w"] = Check("differs", f"Eq. 4's J_w is {_fmt(jw_paper)}, the derivation gives {_fmt(model.jacobian_w)}.")

    printed = table2_printed_chain(chain)
    printed_model = derive(printed)
    diff_rows = []
    # the paper's table against the built-in's rows as its file writes them (the one study that reads D-H rows)
    try:
        _, ours = load_dh_rows(chain)
    except (UsageError, ChainError):  # a chain built in memory: its rows are not at hand
        ours = _printed_rows(printed) if chain.structure_key()[3:] == printed.structure_key()[3:] else None
    theirs = _printed_rows(printed)
    if ours is None:
        diff_rows.append("(the chain was not read from a D-H file: its rows cannot be compared)")
    for i, (row_ours, row_printed, texts) in enumerate(zip(ours or (), theirs, TABLE2_PRINTED)):
        for key, mine, paper, text in zip(("a", "alpha", "d", "theta"), row_ours, row_printed, texts, strict=True):
            if sympy.simplify(paper - mine) != 0:
                diff_rows.append(f"link {i + 1} {key} printed {text}, built-in {sympy.sstr(mine)}")
    pos_check = _compare_position(eqs["eq1"], printed_model.position, "Eq. 1")
    if pos_check.status == "match":
        checks["table2_printed"] = Check("match", "Table 2 as printed (standard D-H) reproduces Eq. 1.")
    else:
        checks["table2_printed"] = Check(
            "differs",
            "Table 2 as printed, with the standard D-H convention A = Rz(theta) Tz(d) Tx(a) Rx(alpha), gives "
            f"d = {_fmt(printed_model.position)}, not Eq. 1 {_fmt(eqs['eq1'])}. The built-in chain differs from the "
            f"printed table in: {'; '.join(diff_rows) or 'nothing'}; with that change it reproduces Eq. 1 "
            f"({checks['eq1'].status}).",
        )

    return {"chain": chain.name, "checks": {k: v.as_dict() for k, v in checks.items()}}
