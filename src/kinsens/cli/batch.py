"""``kinsens batch``: run a batch file with a progress bar and print a one-line summary."""

from __future__ import annotations

import argparse

from kinsens.cli.options import ProgressBar, chosen_units
from kinsens.studies.batch import BatchSummary, load_batch, run_batch


def summary_line(summary: BatchSummary) -> str:
    """The one-line summary the command prints."""
    extra = f" ({summary.computed} computed, {summary.resumed} resumed)" if summary.resumed else ""
    return f"{summary.cases} cases{extra} in {summary.seconds:.1f} s on {summary.where}; wrote {summary.out}"


def run(args: argparse.Namespace) -> int:
    """``kinsens batch FILE [--out PATH] [--workers N] [--scheduler ADDRESS] [--resume] [--units U[,U]]``."""
    units = chosen_units(args)
    batch = load_batch(args.file)
    with ProgressBar("kinsens batch") as bar:
        summary = run_batch(
            batch,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            progress=bar.update,
            units=(units.length, units.angle),
            budget=getattr(args, "budget", None),
            time_limit=getattr(args, "time_limit", None),
        )
    print(summary_line(summary))
    return 0
