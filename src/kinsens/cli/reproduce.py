"""``kinsens reproduce``: the paper's printed results beside the computed ones."""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from kinsens.analysis.worstcase import RTOL
from kinsens.core.convert import RAD_TO_MDEG
from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path
from kinsens.studies import reproduce as study
from kinsens.cli import json_text
from kinsens.cli.options import Units, chosen_units


def in_units(node: Any, units: Units) -> Any:
    """*node* (a row of the study, or part of one) with ``*_um`` and ``*_mdeg`` figures in *units*.

    The keys follow the unit (``sigma_p_nm``, ``sigma_r_arcsec``), as in every
    other command's JSON; the default units leave the row as it is.
    """
    if isinstance(node, dict):
        out = {}
        for key, value in node.items():
            if key.endswith("_um") and isinstance(value, (int, float)):
                out[key[: -len("um")] + units.length] = value / 1e6 * units.length_factor
            elif key.endswith("_mdeg") and isinstance(value, (int, float)):
                out[key[: -len("mdeg")] + units.angle] = value / RAD_TO_MDEG * units.angle_factor
            else:
                out[key] = in_units(value, units)
        return out
    if isinstance(node, list):
        return [in_units(v, units) for v in node]
    return node


def _decimals(units: Units) -> tuple[int, int]:
    """Decimals of the paper's precision (0.1 mdeg, 0.01 um) in *units*: (angle, length)."""
    rd = max(0, 1 + round(-math.log10(units.angle_factor / RAD_TO_MDEG)))
    pd = max(0, 2 + round(-math.log10(units.length_factor / 1e6)))
    return rd, pd


def _text_table(rows: list[dict[str, Any]], units: Units | None = None) -> str:
    units = units or Units()
    rows = [in_units(r, units) for r in rows]
    rk, pk = f"sigma_r_{units.angle}", f"sigma_p_{units.length}"
    rd, pd = _decimals(units)
    head = f"{'arrangement':<12} {'scenario':<14} {f'sigma_r [{units.angle}]':>17} {f'sigma_p [{units.length}]':>19}  {'status':<8} certified"
    sub = f"{'':<12} {'':<14} {'paper':>7} {'computed':>9} {'paper':>7} {'computed':>11}"
    lines = [head, sub, "-" * len(head)]
    notes = []
    for i, r in enumerate(rows, 1):
        pa, co = r["paper"], r["computed"]
        lines.append(
            f"{r['arrangement']:<12} {r['scenario']:<14} {pa[rk]:>7.{rd}f} {co[rk]:>9.{rd + 2}f} "
            f"{pa[pk]:>7.{pd}f} {co[pk]:>11.{pd + 2}f}  {r['status']:<8} {'yes' if r['certified'] else 'NO'}  [{i}]"
        )
        notes.append(f"[{i}] {r['arrangement']} {r['scenario']} ({r['reference']}): {r['note']}")
    n_match = sum(r["status"] == "match" for r in rows)
    lines.append("")
    lines.append(f"{n_match} of {len(rows)} rows match the printed values (computed values rounded to 0.1 mdeg, 0.01 um).")
    lines.append(f"All maxima certified (relative gap <= {RTOL:g}): {'yes' if all(r['certified'] for r in rows) else 'NO'}.")
    lines.append("")
    return "\n".join(lines + notes)


def _markdown(rows: list[dict[str, Any]], units: Units | None = None) -> str:
    units = units or Units()
    rows = [in_units(r, units) for r in rows]
    rk, pk, ru, pu = f"sigma_r_{units.angle}", f"sigma_p_{units.length}", units.angle, units.length
    rd, pd = _decimals(units)
    lines = [
        f"| arrangement | scenario | sigma_r paper [{ru}] | sigma_r computed [{ru}] | sigma_p paper [{pu}] | sigma_p computed [{pu}] | status | certified | note |",
        "|---|---|---:|---:|---:|---:|---|---|---|",
    ]
    for r in rows:
        pa, co = r["paper"], r["computed"]
        note = r["note"].replace("|", "\\|")
        lines.append(
            f"| {r['arrangement']} | {r['scenario']} | {pa[rk]:.{rd}f} | {co[rk]:.{rd + 2}f} | "
            f"{pa[pk]:.{pd}f} | {co[pk]:.{pd + 2}f} | {r['status']} | {'yes' if r['certified'] else 'no'} | {note} |"
        )
    return "\n".join(lines)


def _with_units(row: dict[str, Any]) -> dict[str, Any]:
    """A ``--json`` row with a ``units`` table for its numbers that carry no unit suffix."""
    from kinsens.cli.options import q_units
    from kinsens.model.chain import load_chain

    q = q_units(load_chain(row["arrangement"]))
    return {**row, "units": {"gap": "1", "seconds": "s", "argmax": {"q_r": q, "q_p": q}}}


def run(args: argparse.Namespace) -> int:
    """``kinsens reproduce [--units U[,U]] [--json] [--markdown] [--plot FILE.png|.svg|.pdf]``."""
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
    units = chosen_units(args)
    if getattr(args, "json", False):
        table = {"gap": "1", "seconds": "s", "argmax": "SI: m or rad per joint variable (each row's units.argmax)"}
        print(json_text({"rows": [in_units(_with_units(r), units) for r in rows], "units": table}))
    elif getattr(args, "markdown", False):
        print(_markdown(rows, units))
    else:
        print(_text_table(rows, units))
        print(f"\n({time.perf_counter() - t0:.2f} s)")
    if chart is not None:
        chart(rows, plot)
    return 0
