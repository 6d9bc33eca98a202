"""``kinsens draw``: a 3-D drawing of a chain, to check a chain file against the bench."""

from __future__ import annotations

import argparse

from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain, load_chain
from kinsens.model.units import parse_quantity
from kinsens.plots import check_figure_path, draw_chain, save_figure

__all__ = ["run", "parse_at"]


def parse_at(chain: Chain, text: str | None) -> list[float]:
    """Joint values from ``var=VALUE,...`` (quantities; the others at mid-travel), SI."""
    q = [0.5 * (lo + hi) for lo, hi in chain.ranges]
    if text is None:
        return q
    if not text.strip():
        raise UsageError("--at is empty: give var=VALUE pairs (e.g. theta_t=10deg) or leave --at out")
    seen = set()
    for item in text.split(","):
        if "=" not in item:
            raise UsageError(f"--at: expected var=VALUE, got {item.strip()!r}")
        name, value = (x.strip() for x in item.split("=", 1))
        if name not in chain.variables:
            raise UsageError(f"--at: unknown variable {name!r} (variables: {', '.join(chain.variables)})")
        if name in seen:
            raise UsageError(f"--at: {name!r} given twice")
        seen.add(name)
        i = chain.variables.index(name)
        st = chain.stages[i]
        try:
            q[i] = parse_quantity(value, st.dimension, where=f"--at {name}")
        except Exception as exc:  # ChainError: report as a usage error of the flag
            raise UsageError(str(exc)) from None
        lo, hi = st.range
        if not lo <= q[i] <= hi:
            raise UsageError(f"--at: {name} = {value} is outside the travel [{lo!r}, {hi!r}] (SI)")
    return q


def run(args: argparse.Namespace) -> int:
    """``kinsens draw CHAIN [--at var=VALUE,...] --out FILE.png|svg|pdf``."""
    out = check_figure_path(args.out, "--out")
    chain = load_chain(args.chain)
    q = parse_at(chain, args.at)
    path = save_figure(draw_chain(chain, q), out)
    print(f"wrote {path}")
    return 0
