"""Charts of computed results: design sweeps, the paper reproduced, chains compared, error budgets.

Each function draws a result computed elsewhere -- arrays of :func:`kinsens.studies.sweep.design_sweep`,
the rows of :func:`kinsens.studies.reproduce.reproduce_rows`, a
:class:`kinsens.studies.compare.Comparison`, a :class:`kinsens.analysis.budget.Budget` --
and returns the :class:`matplotlib.figure.Figure`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain
from kinsens.plots.labels import INDICES, UNIT_TEXT, info_of, number_text
from kinsens.plots.output import check_figure_path, new_figure, save_figure

__all__ = ["plot_sweep", "reproduce_chart", "compare_chart", "BUDGET_BARS", "plot_budget"]


# ---------------------------------------------------------------------------
# design sweeps


def plot_sweep(
    x: Sequence[float],
    series: Mapping[str, Sequence[float]],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    ax: Axes | None = None,
    markers: bool = True,
) -> Figure:
    """Lines of several series against one design variable (values already in display units).

    Parameters
    ----------
    x : sequence of float, shape (M,)
    series : mapping label -> sequence of float, each shape (M,)
    xlabel, ylabel, title : str
    ax : Axes, optional
    markers : bool
        Mark the computed points.

    Returns
    -------
    Figure
    """
    fig = ax.figure if ax is not None else new_figure((8.0, 5.0))
    if ax is None:
        ax = fig.add_subplot()
    # marker and dash differ per series too, so coinciding curves stay visible
    styles = [("o", "-"), ("s", "--"), ("^", ":"), ("D", "-."), ("v", (0, (6, 2))), ("P", (0, (1, 2)))]
    for k, (label, y) in enumerate(series.items()):
        marker, dash = styles[k % len(styles)]
        ax.plot(x, y, marker=marker if markers else None, markersize=4.5, linestyle=dash, linewidth=1.8, label=label, fillstyle="none" if k % 2 else "full")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9)
    ax.set_ylim(bottom=0)
    return fig


# ---------------------------------------------------------------------------
# the paper reproduced


def _row_value(part: Any, key: str) -> float | None:
    if not isinstance(part, Mapping):
        return None
    v = part.get(key)
    return None if v is None else float(v)


def reproduce_chart(rows: Sequence[Mapping[str, Any]] | Mapping[str, Any], path: str | os.PathLike[str] | None = None) -> Figure:
    """Paper and computed values side by side for every row of ``kinsens reproduce``.

    Parameters
    ----------
    rows : sequence of mapping, or mapping with key ``"rows"``
        The rows of ``kinsens reproduce --json``: ``arrangement``,
        ``scenario``, ``paper`` and ``computed`` (each with ``sigma_r_mdeg``
        and ``sigma_p_um``) and ``status`` (``"match"`` or ``"differs"``).
    path : str or PathLike, optional
        Also write the chart there (atomically): ``.png``, ``.svg`` or ``.pdf``.

    Returns
    -------
    Figure
        Two panels (sigma_r in mdeg, sigma_p in µm), one pair of bars per row;
        rows whose status is "differs" are labelled in red with "≠".
    """
    if isinstance(rows, Mapping):
        rows = rows["rows"]
    rows = list(rows)
    target = check_figure_path(path) if path is not None else None
    if not rows:
        raise UsageError("no rows to chart")
    labels = []
    for r in rows:
        mark = "  ≠" if r.get("status") == "differs" else ""
        labels.append(f"{r.get('arrangement', '?')}  {r.get('scenario', '?')}{mark}")
    m = len(rows)
    fig = new_figure((13.0, max(6.0, 1.6 + 0.42 * m)))
    axes = fig.subplots(1, 2, sharey=True)
    y = np.arange(m)[::-1].astype(float)
    h = 0.38
    for ax, index in zip(axes, ("sigma_r", "sigma_p")):
        info = INDICES[index]
        paper = [_row_value(r.get("paper"), info.json_key) for r in rows]
        comp = [_row_value(r.get("computed"), info.json_key) for r in rows]
        pv = np.array([np.nan if v is None else v for v in paper])
        cv = np.array([np.nan if v is None else v for v in comp])
        ax.barh(y + h / 2, np.nan_to_num(pv), height=h, color="0.65", label="paper")
        ax.barh(y - h / 2, np.nan_to_num(cv), height=h, color="tab:blue", label="computed (kinsens)")
        top = float(np.nanmax(np.concatenate([pv, cv, [0.0]])))
        top = top if top > 0 else 1.0
        # printed precision for the paper, one more digit for the computed value
        digits = 1 if index == "sigma_r" else 2
        for yy, v in zip(y + h / 2, pv):
            ax.text((0 if np.isnan(v) else v) + 0.01 * top, yy, "n/a" if np.isnan(v) else f"{v:.{digits}f}", va="center", fontsize=7.5, color="0.3")
        for yy, v in zip(y - h / 2, cv):
            ax.text((0 if np.isnan(v) else v) + 0.01 * top, yy, "n/a" if np.isnan(v) else f"{v:.{digits + 1}f}", va="center", fontsize=7.5, color="tab:blue")
        ax.set_xlim(0, top * 1.18)
        ax.set_xlabel(f"{info.tex} [{info.unit}]")
        ax.set_title("orientation, " + info.tex if index == "sigma_r" else "position, " + info.tex, fontsize=11)
        ax.grid(True, axis="x", alpha=0.3)
        for k in range(1, m):
            if rows[k].get("arrangement") != rows[k - 1].get("arrangement"):
                ax.axhline(0.5 * (y[k] + y[k - 1]), color="0.5", linewidth=0.8, linestyle="--")
    axes[0].set_yticks(y)
    axes[0].set_yticklabels(labels, fontsize=9)
    axes[0].set_ylim(-0.7, m - 0.3)
    for tick, r in zip(axes[0].get_yticklabels(), rows):
        if r.get("status") == "differs":
            tick.set_color("firebrick")
    n_diff = sum(1 for r in rows if r.get("status") == "differs")
    fig.suptitle(f"The paper's Eqs. 11-16 and Table 3 reproduced: {m - n_diff} of {m} rows match, {n_diff} differ (≠, red)", fontsize=12)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncols=2, fontsize=9, frameon=False)
    if target is not None:
        save_figure(fig, target)
    return fig


# ---------------------------------------------------------------------------
# several arrangements compared


def compare_chart(result: Any, *, length_unit: str = "um", angle_unit: str = "mdeg") -> Figure:
    """Grouped bar chart of a :class:`kinsens.studies.compare.Comparison`.

    One panel per compared figure (sigma_r, sigma_p, ...), one group of bars
    per scenario, one bar per chain (the same colour in every group).  The
    best chain of a scenario has its value in bold with a ``★``; a bar not
    certified is hatched; a chain without the scenario gets "n/a" instead of a bar.

    Parameters
    ----------
    result : Comparison
        From :func:`kinsens.studies.compare.compare`.
    length_unit, angle_unit : str
        Display units (see :func:`index_info`).

    Returns
    -------
    Figure
    """
    from kinsens.core.convert import ANGLE_UNITS, LENGTH_UNITS
    from kinsens.studies.compare import scenario_label

    chains, scenarios, figures = list(result.chains), list(result.scenarios), list(result.figures)
    n_s, n_c = len(scenarios), len(chains)
    fig = new_figure((max(8.0, 1.2 + n_s * (0.5 + 0.55 * n_c)) , 3.4 * len(figures) + 1.2))
    axes = fig.subplots(len(figures), 1, squeeze=False)[:, 0]
    colours = [f"C{k % 10}" for k in range(n_c)]
    width = 0.8 / n_c
    x0 = np.arange(n_s, dtype=float)
    for ax, f in zip(axes, figures):
        if f.dimension == "length":
            scale, unit = LENGTH_UNITS[length_unit], UNIT_TEXT[length_unit]
        else:
            scale, unit = ANGLE_UNITS[angle_unit], UNIT_TEXT[angle_unit]
        values = [c.values[f.key] * scale for c in result.cells if c.present]
        top = max(values) if values else 1.0
        top = top if top > 0 else 1.0
        for k, chain in enumerate(chains):
            for j, scen in enumerate(scenarios):
                cell = result.cell(chain, scen)
                x = x0[j] - 0.4 + width * (k + 0.5)
                if not cell.present:
                    ax.text(x, 0.02 * top, "n/a", ha="center", va="bottom", fontsize=8, color="0.35", rotation=90)
                    continue
                v = cell.values[f.key] * scale
                certified = cell.certified[f.key]
                ax.bar(x, v, width=width * 0.92, color=colours[k], hatch=None if certified else "//",
                       edgecolor="white" if certified else "black", label=chain if j == 0 or not any(
                           result.cell(chain, s).present for s in scenarios[:j]) else None)
                best = f.key in cell.best
                ax.text(x, v + 0.015 * top, (f"★{number_text(v)}" if best else number_text(v)), ha="center", va="bottom",
                        fontsize=7.5, rotation=90 if n_c > 2 else 0, fontweight="bold" if best else "normal")
        ax.set_xticks(x0)
        ax.set_xticklabels([scenario_label(s) for s in scenarios], fontsize=9)
        ax.set_xlim(-0.6, n_s - 0.4)
        ax.set_ylim(0, top * (1.32 if n_c > 2 else 1.18))
        ax.set_ylabel(f"{info_of(f.key).tex if f.key in INDICES else f.label} [{unit}]")
        ax.grid(True, axis="y", alpha=0.3)
    handles, names = [], []
    for ax in axes:
        for h, n in zip(*ax.get_legend_handles_labels()):
            if n not in names:
                handles.append(h)
                names.append(n)
    fig.legend(handles, names, loc="outside lower center", ncols=min(n_c, 4), fontsize=9, frameon=False)
    state = "every value certified" if result.certified else "hatched: not certified"
    missing = f"; n/a: {len(result.missing)} chain(s) lack a scenario" if result.missing else ""
    fig.suptitle(f"Certified worst cases compared (★ lowest of its scenario; {state}{missing})", fontsize=11)
    return fig


# ---------------------------------------------------------------------------
# error budgets

#: Most bars per panel of :func:`plot_budget`; the smaller contributions are summed into one bar.
BUDGET_BARS = 16


def plot_budget(b: Any, chain: Chain | None = None, *, bars: int = BUDGET_BARS) -> Figure:
    """The error-budget bar chart: contributions, largest first, with the cumulative line.

    Parameters
    ----------
    b : kinsens.analysis.budget.Budget
        From :func:`kinsens.budget`.
    chain : Chain, optional
        Unused except for the title (the budget names its chain).
    bars : int
        Most bars per panel; the rest are summed into one "others" bar.

    Returns
    -------
    Figure
        Two panels (position in µm, rotation in mdeg).  Bars: each component's
        contribution ``h_k |c_k . u|`` at the worst configuration; line (right
        axis): cumulative share of the worst case, which reaches 100 %.
    """
    fig = new_figure((13.0, 6.0))
    axes = fig.subplots(1, 2)
    for ax, (title, ix, info) in zip(
        axes, (("position error", b.position, INDICES["sigma_p"]), ("rotation error", b.rotation, INDICES["sigma_r"]))
    ):
        rows = sorted((c for c in ix.contributions if c.stage in b.active and c.contribution > 0), key=lambda c: -c.contribution)
        labels = [f"{c.stage}.{c.component}" for c in rows]
        vals = [c.contribution * info.scale for c in rows]
        if len(rows) > bars:
            rest = sum(vals[bars - 1 :])
            labels = labels[: bars - 1] + [f"{len(rows) - bars + 1} others"]
            vals = vals[: bars - 1] + [rest]
        x = np.arange(len(vals))
        ax.bar(x, vals, color="tab:blue")
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
        ax.set_ylabel(f"contribution [{info.unit}]")
        total = ix.worst_case * info.scale
        ax.set_title(
            f"{title}: worst case {total:.4g} {info.unit}, RSS {ix.rss * info.scale:.4g} {info.unit}"
            + ("" if ix.certified else " (not certified)"),
            fontsize=10,
        )
        ax.grid(True, axis="y", alpha=0.3)
        twin = ax.twinx()
        cum = np.cumsum(vals) / total * 100 if total > 0 else np.zeros(len(vals))
        twin.plot(x, cum, color="tab:red", marker="o", markersize=3)
        twin.set_ylim(0, 105)
        twin.set_ylabel("cumulative share of the worst case [%]", color="tab:red")
    where = "at the given configuration" if b.at else "at the worst configuration over the workspace"
    fig.suptitle(f"{b.chain}: error budget {where} ({', '.join(b.active)})", fontsize=11)
    return fig
