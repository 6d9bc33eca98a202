"""The four indices as functions of a chain's joint variables: what they depend on, their values, their worst case.

An *index* is one of :data:`INDEX_HALVES`: ``sigma_p`` [m] and ``sigma_r`` [rad], the
sensitivity to the stages' repeatabilities (:func:`kinsens.analysis.sensitivity.sigma`), and
``budget_p`` [m] and ``budget_r`` [rad], the worst-case error budget of every error component
(:func:`kinsens.analysis.budget.budget`).  The ``_p`` indices are read from the position rows
of ``J`` (or of the error Jacobian), the ``_r`` ones from the rotation rows.

What the pictures of :mod:`kinsens.plots` draw is computed here, in SI:

* :func:`index_dependencies` -- the joint variables an index can depend on, read off the
  symbolic Jacobian (or the error Jacobian's columns, :func:`~kinsens.analysis.budget.symbolic_columns`);
* :func:`index_values` -- the index at a batch of configurations;
* :func:`resolve_worst`, :func:`index_worst` -- the worst case a picture marks (given, or
  computed by :func:`~kinsens.analysis.worstcase.search.worst_case` or by the budget), as an
  :class:`IndexWorst` of one index; :func:`column_dependencies` -- the variables it spans;
* :func:`base_configuration`, :func:`index_map`, :func:`index_line`, :func:`constant_value`
  -- the index over a grid of two variables or along one, the others held fixed.

Every result is a frozen dataclass or an array; nothing here draws or prints.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy

from kinsens.core.errors import UsageError
from kinsens.model.chain import Chain, Stage
from kinsens.model.symbolic import derive

__all__ = [
    "INDEX_HALVES",
    "index_half",
    "variable_stage",
    "index_dependencies",
    "index_values",
    "BudgetPart",
    "BudgetWorst",
    "budget_worst",
    "IndexWorst",
    "resolve_worst",
    "index_worst",
    "column_dependencies",
    "base_configuration",
    "grid_axis",
    "IndexMap",
    "index_map",
    "IndexLine",
    "index_line",
    "constant_value",
]

#: The indices and the Jacobian half each is read from: ``"v"`` (``J_v``, position rows)
#: or ``"w"`` (``J_w``, rotation rows).
INDEX_HALVES: Mapping[str, str] = {"sigma_p": "v", "sigma_r": "w", "budget_p": "v", "budget_r": "w"}


def index_half(index: str) -> str:
    """The Jacobian half of *index*: ``"v"`` or ``"w"`` (see :data:`INDEX_HALVES`).

    Raises
    ------
    UsageError
        For a name not in :data:`INDEX_HALVES` (the message lists the known ones).
    """
    try:
        return INDEX_HALVES[index]
    except KeyError:
        raise UsageError(f"unknown index {index!r} (known: {', '.join(INDEX_HALVES)})") from None


def variable_stage(chain: Chain, variable: str) -> Stage:
    """The stage of *chain* whose joint variable is *variable*.

    Raises
    ------
    UsageError
        For a variable the chain does not have (the message lists its variables).
    """
    for s in chain.stages:
        if s.variable == variable:
            return s
    raise UsageError(f"unknown variable {variable!r} of chain {chain.name} (known: {', '.join(chain.variables)})")


# ---------------------------------------------------------------------------
# dependencies and values


def index_dependencies(chain: Chain, active: str | Iterable[str] | None = None, index: str = "sigma_p") -> tuple[str, ...]:
    """Joint variables the index can depend on.

    Read off the symbolic Jacobian (unsimplified, as the worst-case search
    reads them): the variables that appear in the half of ``J`` the index uses (``J_v`` for sigma_p, ``J_w`` for sigma_r),
    restricted to the columns of the active stages.  For ``budget_p`` and ``budget_r``,
    the columns of the error Jacobian (:func:`kinsens.analysis.budget.symbolic_columns`)
    of the active stages' components with a nonzero half-width.

    Parameters
    ----------
    chain : Chain
    active : None, str or iterable of str
        Every stage, a scenario name or stage names.
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}

    Returns
    -------
    tuple of str
        Variable names in stage order.
    """
    half = index_half(index)
    names = set(chain.resolve_active(active))
    if index.startswith("budget"):
        from kinsens.analysis.budget import symbolic_columns

        cols = symbolic_columns(chain)
        rows = slice(0, 3) if half == "v" else slice(3, 6)
        free_b: set[sympy.Symbol] = set()
        for k, ((stage, _), h) in enumerate(zip(chain.error_components, chain.error_half_widths(active))):
            if stage in names and h > 0:
                free_b |= cols[rows, k].free_symbols
        return tuple(s.variable for s in chain.stages if s.symbol in free_b)
    # unsimplified, as kinsens.analysis.worstcase reads them (trigsimp of general chains is slow)
    model = derive(chain, simplify=False)
    if not model.is_closed:  # composed form: nothing to read off, every variable may matter
        return model.dependencies()
    jac = model.jacobian_v if half == "v" else model.jacobian_w
    free: set[sympy.Symbol] = set()
    for j, stage in enumerate(chain.stages):
        if stage.name in names:
            free |= jac[:, j].free_symbols
    return tuple(s.variable for s in chain.stages if s.symbol in free)


def index_values(
    chain: Chain,
    Q: Any,
    active: str | Iterable[str] | None = None,
    index: str = "sigma_p",
    params: Mapping[str, float] | None = None,
) -> np.ndarray:
    """The index at configurations *Q* (through :func:`kinsens.analysis.sensitivity.sigma`).

    Parameters
    ----------
    chain : Chain
    Q : array_like, shape (N, n)
        Joint values, SI, stage order.
    active, params
        As in :func:`kinsens.analysis.sensitivity.sigma`.
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
        The output; a budget index is the exact worst case over the error components'
        box at each configuration (the error Jacobian with the half-widths, as
        :func:`kinsens.analysis.budget.budget` at ``at=`` gives it).

    Returns
    -------
    ndarray, shape (N,)
        sigma_p or budget_p [m], sigma_r or budget_r [rad].
    """
    from kinsens.analysis.sensitivity import sigma, sigma_from_jacobian

    half = index_half(index)
    if index.startswith("budget"):
        from kinsens.codegen.kernels import error_jacobian

        c = chain.with_parameters(params) if params else chain
        h = np.asarray(c.error_half_widths(active), dtype=float)
        # the error Jacobian with the half-widths: sigma_from_jacobian's exact zonotope maximum is the budget
        out = np.atleast_2d(sigma_from_jacobian(error_jacobian(c, np.atleast_2d(np.asarray(Q, dtype=float))), h))
        return np.asarray(out[:, 1] if half == "v" else out[:, 0], dtype=float)
    sr, sp = sigma(chain, np.asarray(Q, dtype=float), active, params)
    return np.asarray(sp if index == "sigma_p" else sr, dtype=float)


# ---------------------------------------------------------------------------
# the worst case a picture marks


@dataclass(frozen=True)
class BudgetPart:
    """One index of a :class:`BudgetWorst`: whether it is certified and the variables its columns depend on."""

    certified: bool
    column_dependencies: tuple[str, ...]


@dataclass(frozen=True)
class BudgetWorst:
    """A :class:`kinsens.analysis.budget.Budget` over the workspace seen as a worst case.

    The fields of :class:`~kinsens.analysis.worstcase.search.WorstCase` the pictures read,
    so the budget indices are marked like sigma.

    Attributes
    ----------
    sigma_p, bound_p : float
        Worst case and certified bound of the position budget [m].
    sigma_r, bound_r : float
        The same of the rotation budget [rad].
    q_p, q_r : mapping of str to float
        Where each is reached: variable -> value (SI).
    certified : bool
        Both indices certified.
    p, r : BudgetPart
        Per index: certified, and the variables of the active error columns.
    """

    sigma_p: float
    sigma_r: float
    bound_p: float
    bound_r: float
    q_p: Mapping[str, float]
    q_r: Mapping[str, float]
    certified: bool
    p: BudgetPart
    r: BudgetPart


def budget_worst(chain: Chain, active: str | Iterable[str] | None) -> BudgetWorst:
    """The budget of *chain* over the workspace (:func:`kinsens.analysis.budget.budget`, 1000 quantile samples) as a :class:`BudgetWorst`."""
    from kinsens.analysis.budget import budget

    b = budget(chain, active, samples=1000)
    return BudgetWorst(
        b.position.worst_case, b.rotation.worst_case, b.position.bound, b.rotation.bound,
        dict(b.position.q), dict(b.rotation.q), b.certified,
        BudgetPart(b.position.certified, index_dependencies(chain, active, "budget_p")),
        BudgetPart(b.rotation.certified, index_dependencies(chain, active, "budget_r")),
    )


def resolve_worst(chain: Chain, active: str | Iterable[str] | None, index: str, worst: Any = None) -> Any:
    """The worst case of (*chain*, *active*) to mark on a picture of *index*.

    Parameters
    ----------
    chain : Chain
    active : None, str or iterable of str
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
    worst : WorstCase, BudgetWorst or alike, optional
        Returned as it is when given (anything with the fields of a
        :class:`~kinsens.analysis.worstcase.search.WorstCase` the pictures read).

    Returns
    -------
    WorstCase or BudgetWorst
        Else computed: :func:`budget_worst` for a budget index,
        :func:`kinsens.analysis.worstcase.search.worst_case` for sigma.
    """
    if worst is None and index.startswith("budget"):
        worst = budget_worst(chain, active)
    if worst is None:
        from kinsens.analysis.worstcase.search import worst_case

        worst = worst_case(chain, active)
    return worst


@dataclass(frozen=True)
class IndexWorst:
    """The worst case of one index, in SI.

    Attributes
    ----------
    value : float
        The largest value found [m or rad].
    bound : float
        Its certified upper bound [m or rad].
    certified : bool
    q : mapping of str to float
        Where *value* is reached: variable -> value (m, rad).
    depends : tuple of str
        The variables the index depends on (those the search searched), stage order.
    """

    value: float
    bound: float
    certified: bool
    q: Mapping[str, float]
    depends: tuple[str, ...]


def index_worst(chain: Chain, active: str | Iterable[str] | None, index: str, worst: Any = None) -> IndexWorst:
    """The worst case of *index* alone, from *worst* (see :func:`resolve_worst`).

    Per-index certification and searched variables when the result carries them
    (``WorstCase.p`` / ``.r``), else the joint flag and :func:`index_dependencies`.

    Parameters
    ----------
    chain : Chain
    active : None, str or iterable of str
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
    worst : WorstCase, BudgetWorst or alike, optional
        Computed when not given.

    Returns
    -------
    IndexWorst
    """
    half = index_half(index)
    worst = resolve_worst(chain, active, index, worst)
    part = getattr(worst, "p" if half == "v" else "r", None)
    searched = getattr(part, "searched", None)
    depends = tuple(searched) if searched is not None else index_dependencies(chain, active, index)
    if half == "v":
        cert = bool(getattr(part, "certified", worst.certified))
        return IndexWorst(float(worst.sigma_p), float(worst.bound_p), cert, dict(worst.q_p), depends)
    cert = bool(getattr(part, "certified", worst.certified))
    return IndexWorst(float(worst.sigma_r), float(worst.bound_r), cert, dict(worst.q_r), depends)


def column_dependencies(chain: Chain, active: str | Iterable[str] | None, index: str, worst: Any) -> tuple[str, ...]:
    """The variables a picture of *index* spans: those its active columns depend on.

    As the worst case read them off the symbolic Jacobian (``worst.p`` / ``worst.r``
    ``.column_dependencies``; none when it has that part but not the field), else
    :func:`index_dependencies`.

    Returns
    -------
    tuple of str
        Variable names in stage order; empty for a constant index.
    """
    part = getattr(worst, "p" if index_half(index) == "v" else "r", None)
    if part is not None:
        return tuple(getattr(part, "column_dependencies", None) or ())
    return index_dependencies(chain, active, index)


# ---------------------------------------------------------------------------
# the index over the workspace


def base_configuration(chain: Chain, q: Mapping[str, float] | None = None, fixed: Mapping[str, float] | None = None) -> np.ndarray:
    """A configuration from *q* and *fixed* (variable -> SI), mid-travel where they say nothing.

    Parameters
    ----------
    chain : Chain
    q : mapping of str to float, optional
        Values of some variables (a worst case's point, say); names the chain lacks are ignored.
    fixed : mapping of str to float, optional
        Values that override those of *q*.

    Returns
    -------
    ndarray, shape (n,)
        Joint values, SI, stage order.
    """
    base = _configuration(chain, q)
    if fixed:
        base = _configuration(chain, {**dict(zip(chain.variables, base)), **fixed})
    return base


def _configuration(chain: Chain, q: Mapping[str, float] | None) -> np.ndarray:
    """A configuration (n,) from *q* (variable -> SI), mid-range where *q* says nothing."""
    base = np.array([0.5 * (lo + hi) for lo, hi in chain.ranges], dtype=float)
    if q:
        for i, v in enumerate(chain.variables):
            if v in q:
                base[i] = float(q[v])
    return base


def grid_axis(stage: Stage, resolution: int) -> np.ndarray:
    """*resolution* evenly spaced values over the stage's travel, both ends included (SI), shape (resolution,)."""
    lo, hi = stage.range
    return np.linspace(lo, hi, resolution)


@dataclass(frozen=True)
class IndexMap:
    """An index over a grid of two joint variables, the others held at *base* (SI).

    Attributes
    ----------
    index : str
    variables : (str, str)
        The variables along *x* and *y*.
    x : ndarray, shape (M,)
        Values of ``variables[0]`` over its travel (m or rad).
    y : ndarray, shape (K,)
        Values of ``variables[1]`` (m or rad).
    values : ndarray, shape (K, M)
        The index at ``(x[j], y[i])`` in row ``i``, column ``j`` [m or rad].
    base : ndarray, shape (n,)
        The configuration the other variables are held at (SI, stage order).
    """

    index: str
    variables: tuple[str, str]
    x: np.ndarray
    y: np.ndarray
    values: np.ndarray
    base: np.ndarray


def index_map(
    chain: Chain,
    variables: tuple[str, str],
    active: str | Iterable[str] | None,
    index: str,
    base: np.ndarray,
    resolution: int,
    params: Mapping[str, float] | None = None,
) -> IndexMap:
    """*index* over the full travels of two variables, *resolution* points each, the others at *base*.

    Parameters
    ----------
    chain : Chain
    variables : (str, str)
    active : None, str or iterable of str
    index : {"sigma_p", "sigma_r", "budget_p", "budget_r"}
    base : ndarray, shape (n,)
        SI, stage order (:func:`base_configuration`).
    resolution : int
    params : mapping, optional
        Parameter values (SI) for :func:`index_values`.

    Returns
    -------
    IndexMap
    """
    sx, sy = variable_stage(chain, variables[0]), variable_stage(chain, variables[1])
    ix, iy = chain.variables.index(sx.variable), chain.variables.index(sy.variable)
    gx, gy = grid_axis(sx, resolution), grid_axis(sy, resolution)
    X, Y = np.meshgrid(gx, gy)
    Q = np.tile(base, (X.size, 1))
    Q[:, ix] = X.ravel()
    Q[:, iy] = Y.ravel()
    Z = index_values(chain, Q, active, index, params).reshape(X.shape)
    return IndexMap(index, (variables[0], variables[1]), gx, gy, Z, base)


@dataclass(frozen=True)
class IndexLine:
    """An index along one joint variable, the others held at *base* (SI).

    Attributes
    ----------
    index, variable : str
    x : ndarray, shape (M,)
        Values of *variable* over its travel (m or rad).
    values : ndarray, shape (M,)
        The index at each [m or rad].
    base : ndarray, shape (n,)
        The configuration the other variables are held at (SI, stage order).
    """

    index: str
    variable: str
    x: np.ndarray
    values: np.ndarray
    base: np.ndarray


def index_line(
    chain: Chain,
    variable: str,
    active: str | Iterable[str] | None,
    index: str,
    base: np.ndarray,
    resolution: int,
    params: Mapping[str, float] | None = None,
) -> IndexLine:
    """*index* over the full travel of *variable*, *resolution* points, the others at *base* (see :func:`index_map`)."""
    g = grid_axis(variable_stage(chain, variable), resolution)
    i = chain.variables.index(variable)
    Q = np.tile(base, (g.size, 1))
    Q[:, i] = g
    return IndexLine(index, variable, g, index_values(chain, Q, active, index, params), base)


def constant_value(chain: Chain, active: str | Iterable[str] | None, index: str) -> float:
    """The value of an index that depends on no joint variable, read at mid-travel [m or rad]."""
    return float(index_values(chain, base_configuration(chain)[None, :], active, index)[0])

