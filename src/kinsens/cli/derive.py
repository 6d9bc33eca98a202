"""``kinsens derive``: human- and machine-readable reports of a derived model."""

from __future__ import annotations

import argparse
import shutil
import sys
from typing import Any

import sympy

from kinsens.model.chain import load_chain
from kinsens.model.transforms import IDENTITY4
from kinsens.model.symbolic import MAX_TRANSFORM_OPS, Model, derive
from kinsens.cli import json_text

__all__ = ["model_dict", "model_text", "model_latex", "collect_trig", "run"]

_PARTS = (
    ("position", "d", "position d (m)"),
    ("rotation", "R", "orientation R"),
    ("jacobian_v", "J_v", "translational Jacobian J_v (rows vx vy vz)"),
    ("jacobian_w", "J_w", "rotational Jacobian J_w (rows wx wy wz)"),
)


def model_dict(model: Model) -> dict[str, Any]:
    """The model as JSON-ready data: expressions as sympy strings (``sstr``).

    Keys: ``chain``, ``frame`` ("dh0" or "base"), ``variables``, ``parameters``
    (name -> metres), ``depends_on`` (variables J depends on), ``position`` (3),
    ``rotation`` (3x3), ``jacobian_v`` (3xn), ``jacobian_w`` (3xn), ``units``
    (of the numbers: parameters in m; the expressions are SI).
    """
    chain = model.chain

    def rows(m: sympy.MatrixBase) -> list[list[str]]:
        return [[sympy.sstr(e) for e in m.row(i)] for i in range(m.rows)]

    return {
        "chain": chain.name,
        "frame": model.frame,
        "variables": list(chain.variables),
        "parameters": dict(chain.parameters),
        "depends_on": list(model.dependencies()),
        "position": [sympy.sstr(e) for e in model.position],
        "rotation": rows(model.rotation),
        "jacobian_v": rows(model.jacobian_v),
        "jacobian_w": rows(model.jacobian_w),
        "units": {
            "parameters": "m",
            "variables": {s.variable: ("m" if s.dimension == "length" else "rad") for s in chain.stages},
            "position": "m",
            "rotation": "1",
            "jacobian_v": "m per joint unit (m or rad)",
            "jacobian_w": "rad per joint unit (m or rad)",
        },
    }


def _pretty(expr: Any) -> str:
    return sympy.pretty(expr, use_unicode=False, wrap_line=False)


def _fits(text: str, width: int) -> bool:
    return max((len(line) for line in text.splitlines()), default=0) <= width


def model_text(model: Model, width: int | None = None) -> str:
    """A readable text report at *width* columns (default: the terminal's width).

    A matrix that fits is drawn whole (sympy's ASCII pretty printer, never
    wrapped); one that does not is listed one entry per line
    (``J_v[0,4] = -l2*sin(theta_t)``, indices from 0).
    """
    if width is None:
        width = shutil.get_terminal_size((100, 24)).columns
    chain = model.chain
    frame = "base frame (base_rotation applied)" if model.frame == "base" else "D-H frame 0"
    if chain.layout == "stack":
        frame = "base frame (stack chain)"
    elif model.frame != "base" and chain.base_transform != IDENTITY4:
        frame = "D-H frame 0 moved by [base]"
    out = [
        f"{chain.name}: {chain.n} stages ({', '.join(f'{s.name}:{s.variable}' for s in chain.stages)}), {frame}",
        f"Jacobian depends on: {', '.join(model.dependencies()) or 'nothing (constant)'}",
    ]
    for attr, sym, label in _PARTS:
        m = getattr(model, attr)
        out += ["", f"{label}:"]
        whole = _pretty(m)
        if _fits(whole, width):
            out.append(whole)
            continue
        for i in range(m.rows):
            for j in range(m.cols):
                name = f"{sym}[{i}]" if m.cols == 1 else f"{sym}[{i},{j}]"
                entry = _pretty(m[i, j])
                if "\n" in entry or len(name) + 3 + len(entry) > width:
                    entry = sympy.sstr(m[i, j])  # one line; the terminal wraps it, no continuation marks
                out.append(f"{name} = {entry}")
    return "\n".join(out) + "\n"


def collect_trig(expr: sympy.Expr) -> sympy.Expr:
    """*expr* with its terms collected on the sines and cosines it contains.

    ``-L sin(t) + h_c sin(t) - h_g sin(t)`` becomes ``(h_c - h_g - L) sin(t)``.
    Exact (an identity of sympy's ``collect``); the trigonometric atoms are
    taken in a fixed (sorted) order, so the output is deterministic.
    """
    expr = sympy.sympify(expr)
    atoms = sorted(expr.atoms(sympy.sin, sympy.cos), key=sympy.default_sort_key)
    if not atoms:
        return sympy.factor_terms(expr)
    collected = sympy.collect(sympy.expand(expr), atoms)
    return collected


def model_latex(model: Model) -> str:
    """LaTeX of d, R, J_v, J_w: one complete ``align*`` environment (needs amsmath).

    Matrices are ``pmatrix``; every entry has its terms collected on the
    trigonometric functions (:func:`collect_trig`).
    """
    frame = "base frame" if model.frame == "base" else "D-H frame 0"
    lines = [f"% {model.chain.name}, {frame} (needs \\usepackage{{amsmath}})", "\\begin{align*}"]
    rows = []
    for attr, sym, _ in _PARTS:
        m = getattr(model, attr).applyfunc(collect_trig)
        body = sympy.latex(m, mat_str="pmatrix", mat_delim="")
        tex_sym = sym.replace("_v", "_{v}").replace("_w", "_{\\omega}")
        rows.append(f"  {tex_sym} &= {body}")
    lines.append(" \\\\\n".join(rows))
    lines.append("\\end{align*}")
    return "\n".join(lines) + "\n"


def composed_text(model: Model) -> str:
    """Report of a model kept in composed form: why, and each stage's placement, axis and motion."""
    chain = model.chain
    out = [
        f"{chain.name}: {chain.n} stages, model frame, structured (composed) form: the closed-form",
        f"kinematics would exceed {MAX_TRANSFORM_OPS} operations per frame, so the chain is kept as the",
        "product of its stage transforms A_i = placement_i Motion(axis_i, motion_i) (the kernels evaluate it).",
    ]
    for stage in chain.stages:
        m = sympy.Matrix(stage.placement)
        origin = ", ".join(sympy.sstr(m[k, 3]) for k in range(3))
        rotation = "identity" if m[:3, :3] == sympy.eye(3) else sympy.sstr(m[:3, :3].tolist())
        out.append(
            f"  {stage.name} ({stage.joint}, {stage.variable}): motion = {sympy.sstr(stage.motion)}, "
            f"axis = ({', '.join(sympy.sstr(c) for c in stage.axis)}), placement origin = ({origin}), rotation = {rotation}"
        )
    return "\n".join(out) + "\n"


def run(args: argparse.Namespace) -> int:
    """``kinsens derive CHAIN [--latex | --json] [--base]``."""
    model = derive(load_chain(args.chain))
    if not model.is_closed:
        if args.json or args.latex or args.base:
            model.require_closed("--json, --latex and --base output")
        sys.stdout.write(composed_text(model))
        return 0
    if args.base:
        model = model.in_base()
    if args.json:
        sys.stdout.write(json_text(model_dict(model)))
        sys.stdout.write("\n")
    elif args.latex:
        sys.stdout.write(model_latex(model))
    else:
        sys.stdout.write(model_text(model))
    return 0
