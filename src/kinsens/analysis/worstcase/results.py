"""The results of the worst-case engine: one index's maximum and both indices' worst case."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = ["IndexMax", "WorstCase"]


@dataclass(frozen=True)
class IndexMax:
    """Maximum of one index (sigma_r or sigma_p) over the workspace.

    Attributes
    ----------
    value : float
        ``sigma`` at :attr:`q` (rad for sigma_r, m for sigma_p).
    bound : float
        Proven upper bound of the index over the whole box of travels.
    q : Mapping[str, float]
        Full in-range configuration (variable -> SI value) attaining :attr:`value`.
    certified : bool
        ``(bound - value) / value <= rtol`` of the search's configuration (0 with a bound
        at most its ``zero_bound`` counts as certified).
    gap : float
        ``(bound - value) / value`` (0 when both are 0).
    searched : tuple of str
        Variables searched (those the Gram matrix of the active columns depends on).
    column_dependencies : tuple of str
        Variables the active columns of the Jacobian block depend on.
    boxes : int
        Boxes evaluated.
    method : str
        ``"zero"``, ``"constant"``, ``"gram"`` (sign vectors enumerated, Gram matrix
        symbolic), ``"gram-numeric"`` (Gram matrix formed in interval arithmetic
        from large column expressions), ``"first-order"`` (many columns) or
        ``"triangle"`` (no closed form: the value from a local search on the
        composed kernels, the bound the smaller of the triangle inequality of
        the columns' reach and the grouped triangle inequality,
        :func:`~kinsens.analysis.worstcase.floors.group_floor`).
    seconds : float
        Wall time.
    work : int
        Work units spent (evaluations times sign vectors), the budget's unit.
    stopped_by : {"work", "time"} or None
        What ended an uncertified search: the work budget, the wall-clock cap;
        None when the search converged.
    columns : tuple of str
        Stages whose columns are active and non-zero.
    at_travel_ends : tuple of str
        Searched variables the index is proven convex in (every active column
        affine in them: linear stages), searched at the ends of their travels only.
    """

    value: float
    bound: float
    q: Mapping[str, float]
    certified: bool
    gap: float
    searched: tuple[str, ...]
    column_dependencies: tuple[str, ...]
    boxes: int
    method: str
    seconds: float
    work: int = 0
    stopped_by: str | None = None
    columns: tuple[str, ...] = ()
    at_travel_ends: tuple[str, ...] = ()


@dataclass(frozen=True)
class WorstCase:
    """Certified worst case of sigma_r and sigma_p over the workspace.

    Attributes
    ----------
    chain : str
        Chain name.
    active : tuple of str
        Active stage names (the others are locked and contribute no error).
    sigma_r, sigma_p : float
        Maximum rotation (rad) and point displacement (m), each computed by
        :func:`kinsens.analysis.sensitivity.sigma` at :attr:`q_r` / :attr:`q_p`.
    q_r, q_p : Mapping[str, float]
        Full in-range configurations (variable -> SI value) attaining them.
    bound_r, bound_p : float
        Upper bounds proven over the whole box of travels (rad, m).
    certified : bool
        Both relative gaps ``(bound - value) / value`` are at most the configuration's ``rtol``.
    r, p : IndexMax
        The details of each index (gap, searched variables, boxes, method, time).
    seconds : float
        Total wall time.
    """

    chain: str
    active: tuple[str, ...]
    sigma_r: float
    sigma_p: float
    q_r: Mapping[str, float]
    q_p: Mapping[str, float]
    bound_r: float
    bound_p: float
    certified: bool
    r: IndexMax = field(repr=False)
    p: IndexMax = field(repr=False)
    seconds: float = 0.0

    @property
    def gap(self) -> float:
        """Largest relative gap of the two indices."""
        return max(self.r.gap, self.p.gap)

    @property
    def gap_r(self) -> float:
        return self.r.gap

    @property
    def gap_p(self) -> float:
        return self.p.gap

    @property
    def searched_r(self) -> tuple[str, ...]:
        return self.r.searched

    @property
    def searched_p(self) -> tuple[str, ...]:
        return self.p.searched

    @property
    def boxes(self) -> int:
        return self.r.boxes + self.p.boxes

    @property
    def work(self) -> int:
        """Work units spent by both searches."""
        return self.r.work + self.p.work

    @property
    def stopped_by(self) -> str | None:
        """``"time"`` if the wall-clock cap cut either search, else ``"work"`` if the budget did, else None."""
        reasons = {self.r.stopped_by, self.p.stopped_by}
        return "time" if "time" in reasons else "work" if "work" in reasons else None
