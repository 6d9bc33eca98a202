"""``kinsens batch``: run a batch file with a progress bar and print a one-line summary."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from kinsens.cli._options import chosen_units
from kinsens.studies.batch import BatchSummary, load_batch, run_batch


def summary_line(summary: BatchSummary) -> str:
    """The one-line summary the command prints."""
    extra = f" ({summary.computed} computed, {summary.resumed} resumed)" if summary.resumed else ""
    return f"{summary.cases} cases{extra} in {summary.seconds:.1f} s on {summary.where}; wrote {summary.out}"


def run(args: argparse.Namespace) -> int:
    """``kinsens batch FILE [--out PATH] [--workers N] [--scheduler ADDRESS] [--resume] [--units U[,U]]``."""
    from tqdm import tqdm

    units = chosen_units(args)
    batch = load_batch(args.file)
    bar: Any = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, initial=done, unit="case", desc="kinsens batch", file=sys.stderr, dynamic_ncols=True)
        else:
            bar.update(done - bar.n)

    try:
        summary = run_batch(
            batch,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            progress=progress,
            units=(units.length, units.angle),
            budget=getattr(args, "budget", None),
            time_limit=getattr(args, "time_limit", None),
        )
    finally:
        if bar is not None:
            bar.close()
    print(summary_line(summary))
    return 0
