"""``kinsens derive``: human- and machine-readable reports of a derived model."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import sympy

from kinsens.model.chain import IDENTITY4, load_chain
from kinsens.model.symbolic import Model, derive

__all__ = ["model_dict", "model_text", "model_latex", "run"]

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
    ``rotation`` (3x3), ``jacobian_v`` (3xn), ``jacobian_w`` (3xn).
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
    }


def model_text(model: Model) -> str:
    """A readable text report (sympy's pretty printer, ASCII)."""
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
    for attr, _, label in _PARTS:
        out += ["", f"{label}:", sympy.pretty(getattr(model, attr), use_unicode=False)]
    return "\n".join(out) + "\n"


def model_latex(model: Model) -> str:
    """LaTeX of d, R, J_v, J_w (one display equation each)."""
    out = [f"% {model.chain.name}, {'base frame' if model.frame == 'base' else 'D-H frame 0'}"]
    for attr, sym, _ in _PARTS:
        out.append(f"{sym} = {sympy.latex(getattr(model, attr))}")
    return "\n".join(out) + "\n"


def run(args: argparse.Namespace) -> int:
    """``kinsens derive CHAIN [--latex | --json] [--base]``."""
    model = derive(load_chain(args.chain))
    if args.base:
        model = model.in_base()
    if args.json:
        json.dump(model_dict(model), sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif args.latex:
        sys.stdout.write(model_latex(model))
    else:
        sys.stdout.write(model_text(model))
    return 0
