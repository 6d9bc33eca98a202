"""``kinsens dh``: the equivalent D-H table of a chain, as Markdown or as a chain file."""

from __future__ import annotations

import argparse

import sympy

from kinsens.core.errors import ChainError
from kinsens.core.fileio import check_output_path, write_atomic
from kinsens.model.chain import Chain, load_chain, parse_chain
from kinsens.model.chain.writer import dh_chain_toml, placement
from kinsens.model.dh import DHTable, StackError, dh_table, pose_difference

__all__ = ["run", "markdown"]


def _display(e: sympy.Expr) -> str:
    """An entry for reading: long rationals (compacted constants) as 12 significant digits."""
    e = sympy.sympify(e)
    e = e.replace(lambda x: x.is_Rational and max(abs(x.p), x.q) > 10**6, lambda x: sympy.Float(x, 12))
    return sympy.sstr(e)


#: Largest difference of the tool pose (m; rotation entries) between a chain and the D-H file written of it.
REPRODUCTION_TOLERANCE = 1e-9


def markdown(chain: Chain, table: DHTable) -> str:
    """The D-H rows of *chain*'s equivalent *table* (and its base and tool transforms) as a Markdown table."""
    head = f"D-H table of {chain.name} ({table.convention} convention; m, rad)"
    lines = [head, "", "| stage | joint | variable | a | alpha | d | theta |", "|---|---|---|---|---|---|---|"]
    for st, row in zip(chain.stages, table.rows):
        cells = [st.name, st.joint, st.variable] + [_display(e) for e in row]
        lines.append("| " + " | ".join(f"`{c}`" if i >= 3 else c for i, c in enumerate(cells)) + " |")
    params = set(chain.parameters)
    rot = sympy.eye(4)
    rot[:3, :3] = sympy.Matrix([[sympy.nsimplify(x) for x in row] for row in chain.base_rotation])
    base = rot * sympy.Matrix(table.base)  # base_rotation folded in, as in the written file
    for title, matrix in (("base (D-H frame 0 in the base frame)", base), ("tool (after the last D-H frame)", table.tool)):
        if sympy.Matrix(matrix) != sympy.eye(4):
            origin, rpy = placement(matrix, params)
            lines += ["", f"{title}: origin = [{', '.join(origin)}], rpy = [{', '.join(rpy)}]"]
    return "\n".join(lines)


def _configurations(chain: Chain, count: int = 5) -> list[list[float]]:
    """Deterministic configurations over the travels: the ends, the middle and two inner points."""
    fractions = (0.0, 1.0, 0.5, 0.2113, 0.7887)[:count]
    return [[lo + f * (hi - lo) for lo, hi in chain.ranges] for f in fractions]


def run(args: argparse.Namespace) -> int:
    """``kinsens dh CHAIN [--convention standard|modified] [--out FILE.toml]``."""
    if args.out is not None:
        check_output_path(args.out, (".toml",), what="--out")  # before any work; x.TOML is a .toml file
    chain = load_chain(args.chain)
    try:
        table = dh_table(chain, args.convention)
    except StackError as exc:
        raise ChainError(str(exc), chain.source or chain.name, "stages") from None
    if args.out is None:
        print(markdown(chain, table))
        return 0
    text = dh_chain_toml(chain, table)
    written = parse_chain(text, file=f"{args.out} (written)")
    worst = pose_difference(chain, written, _configurations(chain))
    if not worst <= REPRODUCTION_TOLERANCE:
        raise ChainError(
            f"the D-H table differs from the chain by {worst:.3g} (tool pose) at a test configuration, over the "
            f"{REPRODUCTION_TOLERANCE:g} allowed: D-H cannot hold this chain well; keep it as it is",
            chain.source or chain.name, "stages",
        )
    path = write_atomic(args.out, text)
    print(f"wrote {path}")
    return 0
