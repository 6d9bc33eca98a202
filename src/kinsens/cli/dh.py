"""``kinsens dh``: the equivalent D-H table of a chain, as Markdown or as a chain file."""

from __future__ import annotations

import argparse

import sympy

from kinsens.cli.chainfile import dh_chain_toml, placement
from kinsens.core.fileio import check_output_path, write_atomic
from kinsens.model.chain import load_chain
from kinsens.model.stack import convert

__all__ = ["run", "markdown"]


def _display(e: sympy.Expr) -> str:
    """An entry for reading: long rationals (compacted constants) as 12 significant digits."""
    e = sympy.sympify(e)
    e = e.replace(lambda x: x.is_Rational and max(abs(x.p), x.q) > 10**6, lambda x: sympy.Float(x, 12))
    return sympy.sstr(e)


def markdown(chain) -> str:
    """The D-H rows of *chain* (and its base and tool transforms) as a Markdown table."""
    head = f"D-H table of {chain.name} ({chain.convention} convention; m, rad)"
    lines = [head, "", "| stage | joint | variable | a | alpha | d | theta |", "|---|---|---|---|---|---|---|"]
    for st in chain.stages:
        cells = [st.name, st.joint, st.variable] + [_display(getattr(st, k)) for k in ("a", "alpha", "d", "theta")]
        lines.append("| " + " | ".join(f"`{c}`" if i >= 3 else c for i, c in enumerate(cells)) + " |")
    params = set(chain.parameters)
    rot = sympy.eye(4)
    rot[:3, :3] = sympy.Matrix([[sympy.nsimplify(x) for x in row] for row in chain.base_rotation])
    base = rot * sympy.Matrix(chain.base_transform)  # base_rotation folded in, as in the written file
    for title, matrix in (("base (D-H frame 0 in the base frame)", base), ("tool (after the last D-H frame)", chain.tool_transform)):
        if sympy.Matrix(matrix) != sympy.eye(4):
            origin, rpy = placement(matrix, params)
            lines += ["", f"{title}: origin = [{', '.join(origin)}], rpy = [{', '.join(rpy)}]"]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """``kinsens dh CHAIN [--convention standard|modified] [--out FILE.toml]``."""
    if args.out is not None:
        check_output_path(args.out, (".toml",), what="--out")  # before any work; x.TOML is a .toml file
    chain = convert(load_chain(args.chain), args.convention)
    if args.out is None:
        print(markdown(chain))
        return 0
    path = write_atomic(args.out, dh_chain_toml(chain))
    print(f"wrote {path}")
    return 0
