"""Pictures of a chain's sensitivity: workspace maps, design sweeps, the paper reproduced.

Every function here draws on a :class:`matplotlib.figure.Figure` made directly
(never through :mod:`matplotlib.pyplot`) and renders PNG files with the Agg
canvas, so importing or using this module neither selects nor changes
matplotlib's global backend: in a notebook (``%matplotlib inline``) the
returned figures display as usual; on the command line no display is needed.

Units on the pictures: sigma_p in micrometres, sigma_r in millidegrees,
angles in degrees, lengths in millimetres.  Computations are in SI.

Main entry points
-----------------
* :func:`plot_index` -- the picture of ``kinsens plot``: the index over the
  joint variables it depends on (heat map for two, line for one, slices
  through the worst case for more, a statement for none), worst case marked.
* :func:`plot_map` / :func:`plot_maps` -- heat maps over chosen variables
  (e.g. the rotary angles of several arrangements on one colour scale).
* :func:`design_sweep` / :func:`plot_sweep` -- certified worst case as a
  parameter or a repeatability changes.
* :func:`reproduce_chart` -- the paper's figures beside the computed ones.
* :func:`plot_budget` -- the error-budget bar chart of ``kinsens budget --plot``.
* :func:`draw_chain` -- the drawing of ``kinsens draw`` (in :mod:`kinsens.plots.frames`,
  re-exported here) of the frames :func:`chain_pose` computes (in :mod:`kinsens.model.numeric`).
* :func:`save_png` -- atomic PNG writing; :func:`cli_plot` -- the command.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from kinsens.analysis.indices import (
    IndexLine,
    IndexMap,
    IndexWorst,
    base_configuration,
    column_dependencies,
    constant_value,
    index_dependencies,
    index_line,
    index_map,
    index_values,
    index_worst,
    resolve_worst,
    variable_stage,
)
from kinsens.core.errors import UsageError
from kinsens.core.fileio import check_output_path, write_atomic
from kinsens.model.chain import Chain, Stage
from kinsens.model.numeric import ChainPose, chain_pose
from kinsens.studies.sweep import design_sweep
from kinsens.plots.frames import draw_chain

if TYPE_CHECKING:  # pragma: no cover
    from kinsens.analysis.worstcase.search import WorstCase

__all__ = [
    "ChainPose",
    "chain_pose",
    "draw_chain",
    "save_figure",
    "check_figure_path",
    "FIGURE_FORMATS",
    "INDICES",
    "IndexInfo",
    "index_dependencies",
    "index_values",
    "plot_index",
    "plot_map",
    "plot_maps",
    "plot_line",
    "design_sweep",
    "plot_sweep",
    "reproduce_chart",
    "plot_budget",
    "save_png",
    "save_figure",
    "check_png_path",
    "check_figure_path",
    "FIGURE_SUFFIXES",
    "index_info",
    "compare_chart",
]

#: File name endings of the figures kinsens writes (the format follows the name).
FIGURE_SUFFIXES: tuple[str, ...] = (".png", ".svg", ".pdf")

#: Size of the figures of :func:`plot_index` (inches) and their resolution (dots per inch).
FIGSIZE = (9.0, 6.0)
DPI = 100


@dataclass(frozen=True)
class IndexInfo:
    """How an index is named and displayed.

    Attributes
    ----------
    name : {"sigma_p", "sigma_r"}
    half : {"v", "w"}
        The Jacobian half it is computed from (``J_v`` or ``J_w``).
    unit : str
        Display unit.
    scale : float
        Display value = SI value * scale.
    tex : str
        Mathtext symbol.
    json_key : str
        Key of the value in ``kinsens reproduce --json`` rows.
    """

    name: str
    half: str
    unit: str
    scale: float
    tex: str
    json_key: str

    def fmt(self, si_value: float) -> str:
        """Display text of an SI value, e.g. ``"6.78 µm"`` (three significant digits, no exponent)."""
        return f"{_num(si_value * self.scale)} {self.unit}"


def _num(x: float, digits: int = 3) -> str:
    """*x* with *digits* significant digits (at least), in plain notation: 9.93, 6780, 0.0123."""
    if x == 0 or not math.isfinite(x):
        return f"{x:.{digits - 1}f}" if x == 0 else f"{x}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(x))))
    return f"{x:.{decimals}f}"


#: The indices: sigma_p [m] shown in µm, sigma_r [rad] shown in mdeg, and the worst-case
#: error budgets (every error component, :func:`kinsens.budget`) in the same units.
INDICES: Mapping[str, IndexInfo] = {
    "sigma_p": IndexInfo("sigma_p", "v", "µm", 1e6, r"$\sigma_p$", "sigma_p_um"),
    "sigma_r": IndexInfo("sigma_r", "w", "mdeg", 180.0 / math.pi * 1e3, r"$\sigma_r$", "sigma_r_mdeg"),
    "budget_p": IndexInfo("budget_p", "v", "µm", 1e6, r"budget$_p$", "budget_p_um"),
    "budget_r": IndexInfo("budget_r", "w", "mdeg", 180.0 / math.pi * 1e3, r"budget$_r$", "budget_r_mdeg"),
}


#: How display units are written on figures.
_UNIT_TEXT = {"um": "µm", "nm": "nm", "mm": "mm", "mdeg": "mdeg", "urad": "µrad", "arcsec": "arcsec"}


def index_info(index: str, length_unit: str = "um", angle_unit: str = "mdeg") -> IndexInfo:
    """The :class:`IndexInfo` of *index* in the chosen display units.

    Parameters
    ----------
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
    length_unit : {"um", "nm", "mm"}
        Unit of sigma_p (:data:`kinsens.core.convert.LENGTH_UNITS`).
    angle_unit : {"mdeg", "urad", "arcsec"}
        Unit of sigma_r (:data:`kinsens.core.convert.ANGLE_UNITS`).
    """
    from kinsens.core.convert import ANGLE_UNITS, LENGTH_UNITS

    base = _info(index)
    unit = length_unit if base.half == "v" else angle_unit
    table = LENGTH_UNITS if base.half == "v" else ANGLE_UNITS
    if unit not in table:
        raise UsageError(f"unknown unit {unit!r} for {index} (known: {', '.join(table)})")
    return IndexInfo(base.name, base.half, _UNIT_TEXT[unit], table[unit], base.tex, f"{base.name}_{unit}")


def _info(index: str | IndexInfo) -> IndexInfo:
    if isinstance(index, IndexInfo):
        return index
    try:
        return INDICES[index]
    except KeyError:
        raise UsageError(f"unknown index {index!r} (known: {', '.join(INDICES)})") from None


# ---------------------------------------------------------------------------
# units and labels of joint variables


def _var_scale(stage: Stage) -> float:
    """Display value per SI value: degrees for angles, millimetres for lengths."""
    return 180.0 / math.pi if stage.dimension == "angle" else 1e3


def _var_unit(stage: Stage) -> str:
    return "deg" if stage.dimension == "angle" else "mm"


def _var_tex(stage: Stage) -> str:
    return f"${sympy.latex(stage.symbol)}$"


def _var_label(stage: Stage) -> str:
    """Axis label, e.g. ``$\\theta_{t}$ (tilt) [deg]``."""
    return f"{_var_tex(stage)} ({stage.name}) [{_var_unit(stage)}]"


def _fmt_var(stage: Stage, value_si: float) -> str:
    unit = "°" if stage.dimension == "angle" else " mm"
    return f"{_var_tex(stage)} = {value_si * _var_scale(stage):.1f}{unit}"


def _scenario_text(chain: Chain, active: str | Iterable[str] | None) -> str:
    names = chain.resolve_active(active)
    if active is None:
        return "all stages"
    if isinstance(active, str):
        return f"scenario {active}"
    return "active: " + ", ".join(names)


def _worst_text(info: IndexInfo, chain: Chain, w: IndexWorst, variables: Sequence[str]) -> str:
    """``★ worst case 9.93 µm (certified) at θt = 1.8°; any θz``.

    Only the variables the index depends on get a value; those of
    *variables* (the plotted ones) it does not depend on are "any".
    """
    dep = [v for v in chain.variables if v in w.depends and v in w.q]
    where = ", ".join(_fmt_var(variable_stage(chain, v), w.q[v]) for v in dep)
    free = [v for v in variables if v not in w.depends]
    if free:
        anys = "any " + ", ".join(_var_tex(variable_stage(chain, v)) for v in free)
        where = f"{where}; {anys}" if where else anys
    head = f"★ worst case {info.fmt(w.value)}"
    if w.certified:
        head += " (certified)"
    else:
        head += f", bound {info.fmt(w.bound)} (not certified)"
    return head + (f" at {where}" if where else "")


def _variation_text(values: np.ndarray, info: IndexInfo, over: str) -> str:
    """``varies by 1.6 % over the travel (9.33 to 9.93 µm)``: the relative spread of a picture."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    if hi <= 0:
        return f"zero {over}"
    pct = 100.0 * (hi - lo) / hi
    if pct < 0.05:
        return f"constant {over} ({_num(hi)} {info.unit})"
    return f"varies by {pct:.1f} % {over} ({_num(lo)} to {_num(hi)} {info.unit})"


def _set_titles(ax: Axes, title: str, notes: Sequence[str]) -> None:
    """The title, and below it the notes (worst case, variation) in smaller type: above the data."""
    # the lowest note starts 11 points above the axes: clear of a star (17 points) on the top edge
    ax.set_title(title, fontsize=11, pad=(13 + 14 * len(notes)) if notes else 12)
    for k, note in enumerate(notes):
        ax.annotate(note, xy=(0.5, 1.0), xycoords="axes fraction", xytext=(0, 11 + 14 * (len(notes) - 1 - k)),
                    textcoords="offset points", ha="center", va="bottom", fontsize=9, color="0.15", annotation_clip=False)


# ---------------------------------------------------------------------------
# drawing


def _new_figure(figsize: tuple[float, float] = FIGSIZE) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _mark_worst(ax: Axes, x: float, y: float) -> None:
    """The worst-case star at (x, y), drawn whole even on the edge of the axes (not clipped).

    Its label is not drawn here: it goes above the axes (:func:`_set_titles`),
    where it covers no data and needs no arrow.
    """
    ax.plot([x], [y], marker="*", markersize=17, color="red", markeredgecolor="white", markeredgewidth=1.2,
            clip_on=False, zorder=6, linestyle="none")


def _color_limits(values: np.ndarray) -> tuple[float, float, bool]:
    """Colour limits; flat maps get a narrow band around the value instead of a noise-driven scale."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    scale = max(abs(lo), abs(hi), 1e-300)
    if hi - lo <= 1e-9 * scale:
        mid = 0.5 * (lo + hi)
        pad = 0.01 * abs(mid) if mid != 0 else 1.0
        return mid - pad, mid + pad, True
    return lo, hi, False


def draw_map(
    chain: Chain,
    m: IndexMap,
    active: str | Iterable[str] | None = None,
    *,
    info: IndexInfo | None = None,
    worst: IndexWorst | None = None,
    ax: Axes | None = None,
    norm: Normalize | None = None,
    colorbar: bool = True,
    title: str | None = None,
    zero_based: bool = False,
    notes: bool = True,
) -> Figure:
    """Draw a computed heat map (:func:`kinsens.analysis.indices.index_map`).

    Parameters
    ----------
    chain : Chain
        The chain *m* was computed for (names, units and travels of its variables).
    m : IndexMap
        The index over the grid, SI: ``m.values`` shape (len(m.y), len(m.x)).
    active : None, str or iterable of str
        The stages *m* was computed with (for the default title).
    info : IndexInfo, optional
        Display name and unit; default ``INDICES[m.index]``.
    worst : IndexWorst, optional
        The worst case to mark and state (:func:`kinsens.analysis.indices.index_worst`).
    ax, norm, colorbar, title, zero_based, notes
        As in :func:`plot_map`.

    Returns
    -------
    Figure
        The axes carry the mesh as ``ax._kinsens_mesh`` (for a shared colour bar).
    """
    info = info if info is not None else _info(m.index)
    variables = m.variables
    stages = [variable_stage(chain, v) for v in variables]
    w = worst
    fig = ax.figure if ax is not None else _new_figure()
    if ax is None:
        ax = fig.add_subplot()
    gx, gy, Z = m.x, m.y, m.values * info.scale
    if norm is None:
        lo, hi, _ = _color_limits(Z)
        norm = Normalize(0.0 if zero_based and lo > 0 else lo, hi)
    mesh = ax.pcolormesh(gx * _var_scale(stages[0]), gy * _var_scale(stages[1]), Z, shading="nearest", cmap="viridis", norm=norm, rasterized=True)
    ax.set_xlabel(_var_label(stages[0]))
    ax.set_ylabel(_var_label(stages[1]))
    lines = []
    if notes:
        if w is not None:
            lines.append(_worst_text(info, chain, w, variables))
        lines.append(_variation_text(Z, info, "over this map"))
    _set_titles(ax, title if title is not None else f"{chain.name}, {_scenario_text(chain, active)}", lines)
    if colorbar:
        cb = fig.colorbar(mesh, ax=ax)
        cb.set_label(f"{info.tex} [{info.unit}]")
    ax.set_xlim(gx[0] * _var_scale(stages[0]), gx[-1] * _var_scale(stages[0]))
    ax.set_ylim(gy[0] * _var_scale(stages[1]), gy[-1] * _var_scale(stages[1]))
    if w is not None:
        base = m.base
        wx, wy = w.q.get(variables[0], base[chain.variables.index(variables[0])]), w.q.get(variables[1], base[chain.variables.index(variables[1])])
        _mark_worst(ax, wx * _var_scale(stages[0]), wy * _var_scale(stages[1]))
    ax._kinsens_mesh = mesh  # type: ignore[attr-defined]  # for callers sharing a colour bar
    return fig


def plot_map(
    chain: Chain,
    variables: Sequence[str],
    active: str | Iterable[str] | None = None,
    *,
    index: str | IndexInfo = "sigma_p",
    worst: WorstCase | None | bool = None,
    fixed: Mapping[str, float] | None = None,
    params: Mapping[str, float] | None = None,
    resolution: int = 121,
    ax: Axes | None = None,
    norm: Normalize | None = None,
    colorbar: bool = True,
    title: str | None = None,
    zero_based: bool = False,
    notes: bool = True,
) -> Figure:
    """Heat map of an index over two joint variables.

    Computed by :func:`kinsens.analysis.indices.index_map` (the worst case by
    :func:`kinsens.analysis.indices.index_worst`), drawn by :func:`draw_map`.

    Parameters
    ----------
    chain : Chain
    variables : pair of str
        The variables on the x and y axes (over their full travel).
    active : None, str or iterable of str
        Every stage, a scenario name or stage names.
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"} or IndexInfo
        The index; an :func:`index_info` picks its display unit.
    worst : WorstCase, None or bool
        The worst case to mark: a :class:`~kinsens.analysis.worstcase.WorstCase`, or
        None/True to compute it with :func:`kinsens.analysis.worstcase.worst_case`,
        or False for no mark.  The variables not plotted are held at the
        worst-case configuration (so the map is a slice through it).
    fixed : mapping, optional
        Values (SI) of variables not plotted, overriding the worst case's.
    params : mapping, optional
        Parameter values (SI) passed to :func:`kinsens.analysis.sensitivity.sigma`.
    resolution : int
        Grid points per axis.
    ax : Axes, optional
        Draw into these axes (their figure is returned); default a new figure.
    norm : Normalize, optional
        Colour scale (share one between panels); default the map's range.
    colorbar : bool
        Add a colour bar to the axes.
    title : str, optional
        Axes title; default ``"<chain>, <scenario>"``.
    zero_based : bool
        Start the colour scale at 0 (default: the map's range).
    notes : bool
        Write the worst case and the variation over the map above the axes.

    Returns
    -------
    Figure
    """
    info = _info(index)
    if len(variables) != 2:
        raise UsageError(f"a heat map needs two variables, got {len(variables)}")
    for v in variables:
        variable_stage(chain, v)
    w = index_worst(chain, active, info.name, None if worst is True else worst) if worst is not False else None
    base = base_configuration(chain, w.q if w else None, fixed)
    m = index_map(chain, (variables[0], variables[1]), active, info.name, base, resolution, params)
    return draw_map(chain, m, active, info=info, worst=w, ax=ax, norm=norm, colorbar=colorbar, title=title,
                    zero_based=zero_based, notes=notes)


def draw_line(
    chain: Chain,
    line: IndexLine,
    active: str | Iterable[str] | None = None,
    *,
    info: IndexInfo | None = None,
    worst: IndexWorst | None = None,
    ax: Axes | None = None,
    title: str | None = None,
    zero_based: bool = False,
    notes: bool = True,
) -> Figure:
    """Draw a computed line (:func:`kinsens.analysis.indices.index_line`).

    Parameters
    ----------
    chain : Chain
        The chain *line* was computed for.
    line : IndexLine
        The index along one variable, SI: ``line.values`` shape (len(line.x),).
    active : None, str or iterable of str
        The stages *line* was computed with (for the default title).
    info : IndexInfo, optional
        Display name and unit; default ``INDICES[line.index]``.
    worst : IndexWorst, optional
        The worst case to mark and state.
    ax, title, zero_based, notes
        As in :func:`plot_line`.

    Returns
    -------
    Figure
    """
    info = info if info is not None else _info(line.index)
    variable = line.variable
    stage = variable_stage(chain, variable)
    w = worst
    fig = ax.figure if ax is not None else _new_figure()
    if ax is None:
        ax = fig.add_subplot()
    i = chain.variables.index(variable)
    y = line.values * info.scale
    x = line.x * _var_scale(stage)
    ax.plot(x, y, color="tab:blue", linewidth=2)
    ax.set_xlabel(_var_label(stage))
    ax.set_ylabel(f"{info.tex} [{info.unit}]")
    ax.grid(True, alpha=0.3)
    # a small margin at both ends of the travel, so a star on an end is drawn whole
    pad_x = 0.02 * (x[-1] - x[0])
    ax.set_xlim(x[0] - pad_x, x[-1] + pad_x)
    flat = _color_limits(y)[2]
    top = max(float(y.max()), w.value * info.scale if w else float(y.max()))
    bottom = float(y.min())
    if flat or zero_based:
        ax.set_ylim(min(0.0, bottom), top * 1.15 if top > 0 else 1.0)
    else:
        span = top - bottom
        ax.set_ylim(bottom - 0.08 * span, top + 0.12 * span)
    lines = []
    if notes:
        if w is not None:
            lines.append(_worst_text(info, chain, w, [variable]))
        lines.append(_variation_text(y, info, f"over the travel of {_var_tex(stage)}"))
    _set_titles(ax, title if title is not None else f"{chain.name}, {_scenario_text(chain, active)}", lines)
    if w is not None:
        _mark_worst(ax, w.q.get(variable, line.base[i]) * _var_scale(stage), w.value * info.scale)
    return fig


def plot_line(
    chain: Chain,
    variable: str,
    active: str | Iterable[str] | None = None,
    *,
    index: str | IndexInfo = "sigma_p",
    worst: WorstCase | None | bool = None,
    fixed: Mapping[str, float] | None = None,
    params: Mapping[str, float] | None = None,
    resolution: int = 401,
    ax: Axes | None = None,
    title: str | None = None,
    zero_based: bool = False,
    notes: bool = True,
) -> Figure:
    """An index along one joint variable (the others held at the worst case).

    Parameters are as in :func:`plot_map`, with one *variable*; *zero_based*
    starts the value axis at 0 (default: zoomed to the curve, with its
    relative variation stated above the axes).  Computed by
    :func:`kinsens.analysis.indices.index_line`, drawn by :func:`draw_line`.

    Returns
    -------
    Figure
    """
    info = _info(index)
    variable_stage(chain, variable)
    w = index_worst(chain, active, info.name, None if worst is True else worst) if worst is not False else None
    base = base_configuration(chain, w.q if w else None, fixed)
    line = index_line(chain, variable, active, info.name, base, resolution, params)
    return draw_line(chain, line, active, info=info, worst=w, ax=ax, title=title, zero_based=zero_based, notes=notes)


def plot_maps(
    chains: Sequence[Chain],
    variables: Sequence[str],
    active: str | Iterable[str] | None = None,
    *,
    index: str = "sigma_p",
    worst: Sequence[WorstCase | None] | bool = True,
    resolution: int = 91,
    title: str | None = None,
) -> Figure:
    """Heat maps of one index for several chains, side by side on one colour scale.

    Parameters
    ----------
    chains : sequence of Chain
        Each must have the *variables* and the *active* scenario/stages.
    variables : pair of str
        x and y variables (e.g. ``("theta_t", "theta_z")``, the rotary angles).
    active, index, resolution
        As in :func:`plot_map`.
    worst : sequence of WorstCase, or bool
        Worst cases to mark (computed when True; none when False).
    title : str, optional
        Figure title.

    Returns
    -------
    Figure
    """
    info = _info(index)
    if worst is True:
        from kinsens.analysis.worstcase.search import worst_case

        worsts: list[Any] = [worst_case(c, active) for c in chains]
    elif worst is False:
        worsts = [False] * len(chains)
    else:
        worsts = list(worst)
    ws = [index_worst(c, active, info.name, wc) if wc is not False else None for c, wc in zip(chains, worsts)]
    maps = [index_map(c, (variables[0], variables[1]), active, info.name, base_configuration(c, w.q if w else None), resolution)
            for c, w in zip(chains, ws)]
    # one colour scale: the range over all maps
    zs = [m.values * info.scale for m in maps]
    lo = min(float(z.min()) for z in zs)
    hi = max(float(z.max()) for z in zs)
    lo, hi, _ = _color_limits(np.array([lo, hi]))
    norm = Normalize(lo, hi)
    fig = _new_figure((5.2 * len(chains) + 1.2, 5.4))
    axes = fig.subplots(1, len(chains), squeeze=False)[0]
    for ax, c, m, w in zip(axes, chains, maps, ws):
        draw_map(c, m, active, info=info, worst=w, ax=ax, norm=norm, colorbar=False, title=c.name)
    cb = fig.colorbar(axes[0]._kinsens_mesh, ax=list(axes), shrink=0.9)
    cb.set_label(f"{info.tex} [{info.unit}]")
    scen = _scenario_text(chains[0], active)
    fig.suptitle(title if title is not None else f"{info.tex} over the workspace, {scen}", fontsize=13)
    return fig


def _constant_figure(chain: Chain, active: str | Iterable[str] | None, info: IndexInfo, value: float) -> Figure:
    """The statement of an index that depends on no joint variable: its *value* (SI) and why."""
    fig = _new_figure()
    ax = fig.add_subplot()
    ax.set_axis_off()
    half = "J_v" if info.half == "v" else r"J_\omega"
    if value == 0.0:
        why = f"The columns of ${half}$ of the active stages are zero:\nno active stage contributes to this index."
    else:
        why = f"This index is constant over the workspace: the columns\nof ${half}$ of the active stages depend on no joint variable."
    ax.text(0.5, 0.62, f"{info.tex} = {info.fmt(value)}", ha="center", va="center", fontsize=28, transform=ax.transAxes)
    ax.text(
        0.5,
        0.38,
        why,
        ha="center",
        va="center",
        fontsize=13,
        transform=ax.transAxes,
    )
    ax.set_title(f"{info.tex} of {chain.name}, {_scenario_text(chain, active)}", fontsize=14)
    return fig


def plot_index(
    chain: Chain,
    active: str | Iterable[str] | None = None,
    *,
    index: str = "sigma_p",
    worst: WorstCase | None = None,
    resolution: int | None = None,
    zero_based: bool = False,
    length_unit: str = "um",
    angle_unit: str = "mdeg",
) -> Figure:
    """The picture of ``kinsens plot``: an index over the variables it depends on.

    * no variable: a statement of the constant value;
    * one: the index along it (line);
    * two: a heat map;
    * more: heat-map slices through the worst-case point for each pair of
      variables (up to four variables), or line slices (more than four).

    The worst case (from :func:`kinsens.analysis.worstcase.worst_case`) is marked and
    labelled; figures are 900 x 600 pixels or larger.  The numbers come from
    :mod:`kinsens.analysis.indices`.

    Parameters
    ----------
    chain : Chain
    active : None, str or iterable of str
        Every stage, a scenario name or stage names.
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
    worst : WorstCase, optional
        Precomputed worst case of (chain, active).
    resolution : int, optional
        Grid points per axis (default 161 for maps, 401 for lines).
    zero_based : bool
        Start the value axis (lines) or the colour scale (maps) at 0.
    length_unit, angle_unit : str
        Display units of sigma_p and sigma_r (see :func:`index_info`).

    Returns
    -------
    Figure
    """
    info = index_info(index, length_unit, angle_unit)
    chain.resolve_active(active)
    worst = resolve_worst(chain, active, info.name, worst)
    # the worst case has read the dependencies off the symbolic Jacobian already
    deps = column_dependencies(chain, active, info.name, worst)
    if not deps:
        return _constant_figure(chain, active, info, constant_value(chain, active, info.name))
    title = f"{info.tex} of {chain.name}, {_scenario_text(chain, active)}"
    if len(deps) == 1:
        fig = plot_line(chain, deps[0], active, index=info, worst=worst, resolution=resolution or 401, title=title, zero_based=zero_based)
        return fig
    if len(deps) == 2:
        return plot_map(chain, deps, active, index=info, worst=worst, resolution=resolution or 161, title=title, zero_based=zero_based)
    w = index_worst(chain, active, info.name, worst)
    base = base_configuration(chain, w.q)
    if len(deps) <= 4:
        pairs = list(itertools.combinations(deps, 2))
        ncols = min(3, len(pairs))
        nrows = math.ceil(len(pairs) / ncols)
        fig = _new_figure((4.6 * ncols + 1.4, 4.0 * nrows + 0.9))
        axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
        res = resolution or 81
        maps = [index_map(chain, p, active, info.name, base, res) for p in pairs]
        zs = [m.values * info.scale for m in maps]
        lo, hi, _ = _color_limits(np.array([min(z.min() for z in zs), max(z.max() for z in zs)]))
        norm = Normalize(0.0 if zero_based and lo > 0 else lo, hi)
        for ax, m in zip(axes, maps):
            others = [v for v in deps if v not in m.variables]
            sub = "slice at " + ", ".join(_fmt_var(variable_stage(chain, v), w.q[v]) for v in others if v in w.q)
            # one label for the whole figure is enough (the suptitle); the star stays on every panel
            draw_map(chain, m, active, info=info, worst=w, ax=ax, norm=norm, colorbar=False, title=sub, notes=False)
        for ax in axes[len(pairs):]:
            ax.set_axis_off()
        cb = fig.colorbar(axes[0]._kinsens_mesh, ax=list(axes[: len(pairs)]), shrink=0.9)
        cb.set_label(f"{info.tex} [{info.unit}]")
        spread = _variation_text(np.concatenate([z.ravel() for z in zs]), info, "over these slices")
        fig.suptitle(f"{title}\n{_worst_text(info, chain, w, deps)}\n{spread}", fontsize=11)
        return fig
    ncols = 3
    nrows = math.ceil(len(deps) / ncols)
    fig = _new_figure((4.4 * ncols, 3.3 * nrows + 0.9))
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, v in zip(axes, deps):
        draw_line(chain, index_line(chain, v, active, info.name, base, resolution or 201), active, info=info, worst=w, ax=ax,
                  title=f"slice along {_var_tex(variable_stage(chain, v))}", zero_based=zero_based, notes=False)
    for ax in axes[len(deps):]:
        ax.set_axis_off()
    fig.suptitle(f"{title}: slices through the worst case\n{_worst_text(info, chain, w, [])}", fontsize=11)
    return fig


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
    fig = ax.figure if ax is not None else _new_figure((8.0, 5.0))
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
    target = check_png_path(path) if path is not None else None
    if not rows:
        raise UsageError("no rows to chart")
    labels = []
    for r in rows:
        mark = "  ≠" if r.get("status") == "differs" else ""
        labels.append(f"{r.get('arrangement', '?')}  {r.get('scenario', '?')}{mark}")
    m = len(rows)
    fig = _new_figure((13.0, max(6.0, 1.6 + 0.42 * m)))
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
        save_png(fig, target)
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
    fig = _new_figure((max(8.0, 1.2 + n_s * (0.5 + 0.55 * n_c)) , 3.4 * len(figures) + 1.2))
    axes = fig.subplots(len(figures), 1, squeeze=False)[:, 0]
    colours = [f"C{k % 10}" for k in range(n_c)]
    width = 0.8 / n_c
    x0 = np.arange(n_s, dtype=float)
    for ax, f in zip(axes, figures):
        if f.dimension == "length":
            scale, unit = LENGTH_UNITS[length_unit], _UNIT_TEXT[length_unit]
        else:
            scale, unit = ANGLE_UNITS[angle_unit], _UNIT_TEXT[angle_unit]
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
                ax.text(x, v + 0.015 * top, (f"★{_num(v)}" if best else _num(v)), ha="center", va="bottom",
                        fontsize=7.5, rotation=90 if n_c > 2 else 0, fontweight="bold" if best else "normal")
        ax.set_xticks(x0)
        ax.set_xticklabels([scenario_label(s) for s in scenarios], fontsize=9)
        ax.set_xlim(-0.6, n_s - 0.4)
        ax.set_ylim(0, top * (1.32 if n_c > 2 else 1.18))
        ax.set_ylabel(f"{_info(f.key).tex if f.key in INDICES else f.label} [{unit}]")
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
    fig = _new_figure((13.0, 6.0))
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


# ---------------------------------------------------------------------------
# files and the command


def check_figure_path(path: str | os.PathLike[str], what: str = "output") -> Path:
    """Validate an output path for a figure: a suffix of :data:`FIGURE_SUFFIXES`, an existing writable folder.

    The rule of every output (:func:`kinsens.core.fileio.check_output_path`),
    with the figure formats; *what* names the path in messages (``"--plot"``).

    Raises
    ------
    UsageError
        When the name does not end in ``.png``, ``.svg`` or ``.pdf`` (any letter
        case), names a folder, or its folder does not exist or is not writable,
        or the path exists and is not a regular file, or lies inside the
        installed package (:func:`kinsens.core.fileio.check_output`).
    """
    return check_output_path(path, FIGURE_SUFFIXES, what=what)


#: Kept for callers of earlier versions: the same check, for every figure format.
check_png_path = check_figure_path


def save_figure(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Write *fig* atomically in the format its name says (``.png``, ``.svg`` or ``.pdf``).

    Written through :func:`kinsens.core.fileio.write_atomic` (temporary file
    in the same folder, then ``os.replace``; normal permissions for the umask).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    UsageError
        For a bad path (see :func:`check_figure_path`) or when writing fails.
    """
    p = check_figure_path(path)
    fmt = p.suffix.lower().lstrip(".")
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    # fixed metadata: the same figure gives the same bytes (no creation date in SVG/PDF)
    meta: dict[str, Any] = {"png": {}, "svg": {"Date": None}, "pdf": {"CreationDate": None, "ModDate": None}}[fmt]
    try:
        write_atomic(p, lambda fh: fig.savefig(fh, format=fmt, dpi=fig.dpi, metadata=meta))
    except OSError as exc:
        raise UsageError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
    return p


#: Kept for callers of earlier versions: writes any of the :data:`FIGURE_SUFFIXES`.
save_png = save_figure


# ---------------------------------------------------------------------------
# drawing a chain (kinsens draw): in kinsens.plots.frames, re-exported here

#: Output formats of :func:`save_figure` (the :data:`FIGURE_SUFFIXES` without their dots).
FIGURE_FORMATS = tuple(s.lstrip(".") for s in FIGURE_SUFFIXES)
