"""``kinsens plot``: a map of an index over the workspace, written as a figure."""

from __future__ import annotations

import argparse

from kinsens.model.chain import load_chain
from kinsens.plots import check_png_path, plot_index, save_png


def run(args: argparse.Namespace) -> int:
    """``kinsens plot CHAIN [--scenario NAME] [--index sigma_p|sigma_r] --out FILE.png``."""
    out = check_png_path(args.out)
    chain = load_chain(args.chain)
    chain.resolve_active(args.scenario)
    fig = plot_index(chain, args.scenario, index=args.index)
    save_png(fig, out)
    print(f"wrote {out}")
    return 0
