"""How the pictures name things: the indices and their display units, joint variables, titles and notes.

Units on the pictures: sigma_p and budget_p in micrometres, sigma_r and budget_r in
millidegrees (others through :func:`index_info`), joint angles in degrees, joint lengths in
millimetres.  The numbers arrive in SI and are scaled here for display only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy
from matplotlib.axes import Axes

from kinsens.analysis.indices import INDEX_HALVES, IndexWorst, variable_stage
from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain, Stage

__all__ = [
    "IndexInfo",
    "INDICES",
    "UNIT_TEXT",
    "index_info",
    "info_of",
    "number_text",
    "var_scale",
    "var_tex",
    "var_label",
    "var_value_text",
    "scenario_text",
    "worst_text",
    "variation_text",
    "set_titles",
]


@dataclass(frozen=True)
class IndexInfo:
    """How an index is named and displayed.

    Attributes
    ----------
    name : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
    half : {"v", "w"}
        The Jacobian half it is computed from (``J_v`` or ``J_w``,
        :data:`kinsens.analysis.indices.INDEX_HALVES`).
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
        return f"{number_text(si_value * self.scale)} {self.unit}"


def number_text(x: float, digits: int = 3) -> str:
    """*x* with *digits* significant digits (at least), in plain notation: 9.93, 6780, 0.0123."""
    if x == 0 or not math.isfinite(x):
        return f"{x:.{digits - 1}f}" if x == 0 else f"{x}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(x))))
    return f"{x:.{decimals}f}"


#: The indices: sigma_p [m] shown in µm, sigma_r [rad] shown in mdeg, and the worst-case
#: error budgets (every error component, :func:`kinsens.budget`) in the same units.
INDICES: Mapping[str, IndexInfo] = {
    "sigma_p": IndexInfo("sigma_p", INDEX_HALVES["sigma_p"], "µm", 1e6, r"$\sigma_p$", "sigma_p_um"),
    "sigma_r": IndexInfo("sigma_r", INDEX_HALVES["sigma_r"], "mdeg", 180.0 / math.pi * 1e3, r"$\sigma_r$", "sigma_r_mdeg"),
    "budget_p": IndexInfo("budget_p", INDEX_HALVES["budget_p"], "µm", 1e6, r"budget$_p$", "budget_p_um"),
    "budget_r": IndexInfo("budget_r", INDEX_HALVES["budget_r"], "mdeg", 180.0 / math.pi * 1e3, r"budget$_r$", "budget_r_mdeg"),
}


#: How display units are written on figures.
UNIT_TEXT = {"um": "µm", "nm": "nm", "mm": "mm", "mdeg": "mdeg", "urad": "µrad", "arcsec": "arcsec"}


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

    base = info_of(index)
    unit = length_unit if base.half == "v" else angle_unit
    table = LENGTH_UNITS if base.half == "v" else ANGLE_UNITS
    if unit not in table:
        raise UsageError(f"unknown unit {unit!r} for {index} (known: {', '.join(table)})")
    return IndexInfo(base.name, base.half, UNIT_TEXT[unit], table[unit], base.tex, f"{base.name}_{unit}")


def info_of(index: str | IndexInfo) -> IndexInfo:
    """*index* itself when it is an :class:`IndexInfo`, else its entry of :data:`INDICES` (default units).

    Raises
    ------
    UsageError
        For a name not in :data:`INDICES` (the message lists the known ones).
    """
    if isinstance(index, IndexInfo):
        return index
    try:
        return INDICES[index]
    except KeyError:
        raise UsageError(f"unknown index {index!r} (known: {', '.join(INDICES)})") from None


# ---------------------------------------------------------------------------
# units and labels of joint variables


def var_scale(stage: Stage) -> float:
    """Display value per SI value: degrees for angles, millimetres for lengths."""
    return 180.0 / math.pi if stage.dimension == "angle" else 1e3


def _var_unit(stage: Stage) -> str:
    """Display unit of a joint variable: ``"deg"`` or ``"mm"``."""
    return "deg" if stage.dimension == "angle" else "mm"


def var_tex(stage: Stage) -> str:
    """Mathtext of the stage's joint variable, e.g. ``$\\theta_{t}$``."""
    return f"${sympy.latex(stage.symbol)}$"


def var_label(stage: Stage) -> str:
    """Axis label, e.g. ``$\\theta_{t}$ (tilt) [deg]``."""
    return f"{var_tex(stage)} ({stage.name}) [{_var_unit(stage)}]"


def var_value_text(stage: Stage, value_si: float) -> str:
    """A joint value for display, e.g. ``$\\theta_{t}$ = 1.8°`` or ``$d_{x1}$ = 150.0 mm`` (*value_si* in rad or m)."""
    unit = "°" if stage.dimension == "angle" else " mm"
    return f"{var_tex(stage)} = {value_si * var_scale(stage):.1f}{unit}"


def scenario_text(chain: Chain, active: str | Iterable[str] | None) -> str:
    """What moves, for titles: ``"all stages"``, ``"scenario <name>"`` or ``"active: a, b"``."""
    names = chain.resolve_active(active)
    if active is None:
        return "all stages"
    if isinstance(active, str):
        return f"scenario {active}"
    return "active: " + ", ".join(names)


def worst_text(info: IndexInfo, chain: Chain, w: IndexWorst, variables: Sequence[str]) -> str:
    """``★ worst case 9.93 µm (certified) at θt = 1.8°; any θz``.

    Only the variables the index depends on get a value; those of
    *variables* (the plotted ones) it does not depend on are "any".
    """
    dep = [v for v in chain.variables if v in w.depends and v in w.q]
    where = ", ".join(var_value_text(variable_stage(chain, v), w.q[v]) for v in dep)
    free = [v for v in variables if v not in w.depends]
    if free:
        anys = "any " + ", ".join(var_tex(variable_stage(chain, v)) for v in free)
        where = f"{where}; {anys}" if where else anys
    head = f"★ worst case {info.fmt(w.value)}"
    if w.certified:
        head += " (certified)"
    else:
        head += f", bound {info.fmt(w.bound)} (not certified)"
    return head + (f" at {where}" if where else "")


def variation_text(values: np.ndarray, info: IndexInfo, over: str) -> str:
    """``varies by 1.6 % over the travel (9.33 to 9.93 µm)``: the relative spread of a picture."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    if hi <= 0:
        return f"zero {over}"
    pct = 100.0 * (hi - lo) / hi
    if pct < 0.05:
        return f"constant {over} ({number_text(hi)} {info.unit})"
    return f"varies by {pct:.1f} % {over} ({number_text(lo)} to {number_text(hi)} {info.unit})"


def set_titles(ax: Axes, title: str, notes: Sequence[str]) -> None:
    """The title, and below it the notes (worst case, variation) in smaller type: above the data."""
    # the lowest note starts 11 points above the axes: clear of a star (17 points) on the top edge
    ax.set_title(title, fontsize=11, pad=(13 + 14 * len(notes)) if notes else 12)
    for k, note in enumerate(notes):
        ax.annotate(note, xy=(0.5, 1.0), xycoords="axes fraction", xytext=(0, 11 + 14 * (len(notes) - 1 - k)),
                    textcoords="offset points", ha="center", va="bottom", fontsize=9, color="0.15", annotation_clip=False)
