"""``kinsens reproduce``: the paper's printed results beside the computed ones."""

from __future__ import annotations

import argparse
import time
from typing import Any

from kinsens.analysis.worstcase import RTOL
from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path
from kinsens.studies import reproduce as study
from kinsens.cli import json_text


def _text_table(rows: list[dict[str, Any]]) -> str:
    head = f"{'arrangement':<12} {'scenario':<14} {'sigma_r [mdeg]':>17} {'sigma_p [um]':>19}  {'status':<8} certified"
    sub = f"{'':<12} {'':<14} {'paper':>7} {'computed':>9} {'paper':>7} {'computed':>11}"
    lines = [head, sub, "-" * len(head)]
    notes = []
    for i, r in enumerate(rows, 1):
        pa, co = r["paper"], r["computed"]
        lines.append(
            f"{r['arrangement']:<12} {r['scenario']:<14} {pa['sigma_r_mdeg']:>7.1f} {co['sigma_r_mdeg']:>9.3f} "
            f"{pa['sigma_p_um']:>7.2f} {co['sigma_p_um']:>11.4f}  {r['status']:<8} {'yes' if r['certified'] else 'NO'}  [{i}]"
        )
        notes.append(f"[{i}] {r['arrangement']} {r['scenario']} ({r['reference']}): {r['note']}")
    n_match = sum(r["status"] == "match" for r in rows)
    lines.append("")
    lines.append(f"{n_match} of {len(rows)} rows match the printed values (computed values rounded to 0.1 mdeg, 0.01 um).")
    lines.append(f"All maxima certified (relative gap <= {RTOL:g}): {'yes' if all(r['certified'] for r in rows) else 'NO'}.")
    lines.append("")
    return "\n".join(lines + notes)


def _markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| arrangement | scenario | sigma_r paper [mdeg] | sigma_r computed [mdeg] | sigma_p paper [um] | sigma_p computed [um] | status | certified | note |",
        "|---|---|---:|---:|---:|---:|---|---|---|",
    ]
    for r in rows:
        pa, co = r["paper"], r["computed"]
        note = r["note"].replace("|", "\\|")
        lines.append(
            f"| {r['arrangement']} | {r['scenario']} | {pa['sigma_r_mdeg']:.1f} | {co['sigma_r_mdeg']:.3f} | "
            f"{pa['sigma_p_um']:.2f} | {co['sigma_p_um']:.4f} | {r['status']} | {'yes' if r['certified'] else 'no'} | {note} |"
        )
    return "\n".join(lines)


def _with_units(row: dict[str, Any]) -> dict[str, Any]:
    """A ``--json`` row with a ``units`` table for its numbers that carry no unit suffix."""
    from kinsens.cli._options import q_units
    from kinsens.model.chain import load_chain

    q = q_units(load_chain(row["arrangement"]))
    return {**row, "units": {"gap": "1", "seconds": "s", "argmax": {"q_r": q, "q_p": q}}}


def run(args: argparse.Namespace) -> int:
    """``kinsens reproduce [--json] [--markdown] [--plot FILE.png|.svg|.pdf]``."""
    if getattr(args, "json", False) and getattr(args, "markdown", False):
        raise UsageError("choose one of --json and --markdown")
    plot = getattr(args, "plot", None)
    chart = None
    if plot is not None:
        from kinsens.plots import FIGURE_SUFFIXES

        check_output_path(plot, FIGURE_SUFFIXES, what="--plot")
        try:
            from kinsens.plots import reproduce_chart as chart
        except ImportError:
            raise UsageError("--plot needs kinsens.plots.reproduce_chart, which is not available") from None
    t0 = time.perf_counter()
    rows = study.reproduce_rows()
    if getattr(args, "json", False):
        print(json_text({"rows": [_with_units(r) for r in rows]}))
    elif getattr(args, "markdown", False):
        print(_markdown(rows))
    else:
        print(_text_table(rows))
        print(f"\n({time.perf_counter() - t0:.2f} s)")
    if chart is not None:
        chart(rows, plot)
    return 0
